"""Which container a path holds, from its name and first bytes: MCAP, ROS 1 bag, ROS 2 bag folder, LiDAR
pcap, or (``scan_files`` / ``dataset_source``) scan files, a glob of them, a dataset folder, a
scan-schema Parquet.

The magic numbers live here so that the sources and the factory share them without importing
each other.
"""

from __future__ import annotations

from pathlib import Path

from harpnext.data.layout import MANIFEST_NAME
from pipeline.errors import LogError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
# libpcap files: microsecond and nanosecond variants, either byte order; pcapng's section header
PCAP_MAGICS = (b"\xd4\xc3\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d")
PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"
SALVAGE_HINT = "rerun with --salvage to keep every complete message before the damage"


INPUT_KINDS = (
    "an MCAP file, ROS 1 bag, ROS 2 bag folder, LiDAR pcap, scan file(s) (.bin, .pcd.bin, .pcd, .ply, "
    ".las/.laz, .npy/.npz; a file, folder or glob), a dataset folder (manifest.json) or a scan-schema "
    ".parquet"
)


def is_bag_folder(path: Path) -> bool:
    """A ROS 2 bag folder (the only input kind whose folder the output must not go into)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def is_dataset_folder(path: Path) -> bool:
    """A converted dataset (``harpnext convert`` output): a folder with a manifest."""
    return path.is_dir() and (path / MANIFEST_NAME).is_file()


def detect_container(path: Path) -> str:
    """'mcap', 'ros1-bag', 'ros2-bag', 'pcap', 'scan-files', 'dataset' or 'scan-parquet' from the path."""
    from pipeline.sources.scan_files import is_glob, is_scan_input

    if path.is_dir():
        if is_bag_folder(path):
            return "ros2-bag"
        if is_dataset_folder(path):
            return "dataset"
        if is_scan_input(path):
            return "scan-files"
        raise LogError(
            f"{path}: a folder with no metadata.yaml (ROS 2 bag), manifest.json (dataset) or scan files"
        )
    if not path.exists():
        if is_glob(str(path)):
            return "scan-files"
        raise LogError(f"{path}: no such file")
    if path.suffix == ".parquet":
        from pipeline.sources.dataset_source import is_scan_parquet

        if is_scan_parquet(path):  # pyarrow loads here, only for a .parquet input
            return "scan-parquet"
    if is_scan_input(path):
        return "scan-files"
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
        f"{path}: not an MCAP file, ROS 1 bag, pcap or other known input (unrecognised first bytes); "
        f"inputs: {INPUT_KINDS}"
    )
