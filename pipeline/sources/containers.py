"""Which container a path holds (MCAP, ROS 1 bag, ROS 2 bag folder, pcap), from its name and first bytes.

The magic numbers live here so that the sources and the factory share them without importing
each other.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import LogError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
# libpcap files: microsecond and nanosecond variants, either byte order; pcapng's section header
PCAP_MAGICS = (b"\xd4\xc3\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d")
PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"
SALVAGE_HINT = "rerun with --salvage to keep every complete message before the damage"


def detect_container(path: Path) -> str:
    """'mcap', 'ros1-bag', 'ros2-bag' or 'pcap' from the path and its first bytes."""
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
    if head[:4] in PCAP_MAGICS:
        return "pcap"
    if head.startswith(PCAPNG_MAGIC):
        raise LogError(
            f"{path}: a pcapng capture; packets are read from classic pcap files",
            hint=f"convert it first: editcap -F pcap {path.name} {path.stem}.pcap",
        )
    raise LogError(
        f"{path}: not an MCAP file, ROS 1 bag, ROS 2 bag folder or pcap (unrecognised first bytes)"
    )
