"""The source interface and ``open_source``, which picks the implementation from the path."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator, Protocol

from pipeline.errors import LogError

from pipeline.sources.records import Record


class Source(Protocol):
    """A log opened read-only. ``records()`` is a one-pass iterator in log order."""

    path: Path
    container: str        # "mcap" | "ros1-bag" | "ros2-bag"
    profile: str          # MCAP profile ("ros1", "ros2", "" ...)
    library: str

    def records(self) -> Iterator[Record]: ...

    def progress(self) -> float | None:
        """Fraction of the log consumed so far (0..1), or None if unknown."""
        ...

    def close(self) -> None: ...


ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def detect_container(path: Path) -> str:
    """'mcap', 'ros1-bag' or 'ros2-bag' from the path and its first bytes."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2-bag"
        raise LogError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.suffix == ".db3" and (path.parent / "metadata.yaml").is_file():
        return "ros2-bag"
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if not head:
        raise LogError(f"{path}: the file is empty")
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ROS1_MAGIC):
        return "ros1-bag"
    raise LogError(f"{path}: not an MCAP file, ROS 1 bag or ROS 2 bag folder (unrecognised first bytes)")


def open_source(path: str | Path, salvage: bool = False) -> Source:
    """Open a log read-only with the source for its container.

    With ``salvage``, a bag whose index or summary is damaged is read front to back instead:
    a ROS 1 bag chunk by chunk, a ROS 2 bag's single MCAP storage file as a stream.
    """
    from pipeline.errors import CorruptLogError

    path = Path(path)
    kind = detect_container(path)
    if kind == "mcap":
        from pipeline.sources.mcap_source import McapSource

        return McapSource(path)
    if kind == "ros1-bag":
        from pipeline.sources.rosbag_source import Ros1BagSource

        try:
            return Ros1BagSource(path)
        except CorruptLogError:
            if not salvage:
                raise
            from pipeline.sources.ros1_stream import Ros1BagStreamSource

            return Ros1BagStreamSource(path)
    from pipeline.sources.rosbag_source import Ros2BagSource

    folder = path.parent if path.suffix == ".db3" else path
    try:
        return Ros2BagSource(folder)
    except CorruptLogError:
        storage = sorted(folder.glob("*.mcap"))
        if not salvage or len(storage) != 1:
            raise
        from pipeline.sources.mcap_source import McapSource

        src = McapSource(storage[0])
        src.container = "ros2-bag"
        return src
