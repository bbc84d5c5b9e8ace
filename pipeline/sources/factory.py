"""``open_source``: the source for a path, picked by its container (see ``containers``)."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import CorruptLogError
from pipeline.sources.base import Source
from pipeline.sources.containers import detect_container


def open_source(path: str | Path, salvage: bool = False, *, fields: str | None = None) -> Source:
    """Open a log read-only with the source for its container.

    Scan files, dataset folders and scan-schema Parquet files are sources too (``scan_files``,
    ``dataset_source``); ``fields`` ("x,y,z,intensity,...") gives the column layout of headerless
    scan files.

    With ``salvage``, a bag whose index or summary is damaged is read front to back instead:
    a ROS 1 bag chunk by chunk, a ROS 2 bag's single MCAP storage file as a stream.
    """
    path = Path(path)
    kind = detect_container(path)
    if fields is not None and kind != "scan-files":
        from harpnext.errors import InputError

        raise InputError("--fields applies to scan files (.bin, .npy ...), not to logs or datasets")
    if kind == "scan-files":
        from pipeline.sources.scan_files import ScanFilesSource

        return ScanFilesSource(path, fields=fields)
    if kind in ("dataset", "scan-parquet"):
        from pipeline.sources.dataset_source import DatasetSource

        return DatasetSource(path)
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
