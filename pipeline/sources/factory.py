"""``open_source``: the source for a path, picked by its container (see ``containers``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.object_store import is_url
from pipeline.sources.base import Source
from pipeline.sources.containers import detect_container

if TYPE_CHECKING:
    from pipeline.packets.velodyne_settings import VelodyneSettings


def open_source(
    path: str | Path,
    salvage: bool = False,
    *,
    sensor_metadata: str | Path | None = None,
    fields: str | None = None,
    velodyne: VelodyneSettings | None = None,
) -> Source:
    """Open a log read-only with the source for its container.

    With ``salvage``, logs are read front to back by readers that skip damaged regions and
    resynchronise on the next valid record (their ``damage`` lists what was lost): an MCAP file
    record by record, a ROS 1 bag chunk by chunk, a ROS 2 bag's single MCAP storage file as an MCAP
    stream. A ROS 2 bag with sqlite3 storage has no salvage reader and is read through rosbags.

    A pcap of LiDAR packets is decoded into clouds (``pcap_source``); an Ouster pcap needs its
    metadata JSON: ``sensor_metadata``, else ``<name>.json`` beside it. ``velodyne``: the Velodyne
    decoder's model, calibration and range window for a Velodyne pcap (packet topics of logs take
    theirs through ``pipeline.packets.assembler.ScanAssembler``).

    Scan files, dataset folders and scan-schema Parquet files are sources too (``scan_files``,
    ``dataset_source``); ``fields`` ("x,y,z,intensity,...") gives the column layout of headerless
    scan files.

    An MCAP on an object store (a URL string, ``s3://bucket/log.mcap``) is read in place, from one
    streamed GET (``remote_source``).
    """
    if is_url(path):
        from pipeline.sources.remote_source import open_remote_source

        return open_remote_source(str(path), salvage)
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

        return McapSource(path, salvage=salvage)
    if kind == "pcap":
        from pipeline.sources.pcap_source import PcapSource

        return PcapSource(path, sensor_metadata=sensor_metadata, velodyne=velodyne)
    return _open_bag(path, kind, salvage)


def _open_bag(path: Path, kind: str, salvage: bool) -> Source:
    """A ROS 1 bag or ROS 2 bag folder; with ``salvage``, its streaming reader where it has one."""
    if kind == "ros1-bag":
        if salvage:
            from pipeline.sources.ros1_stream import Ros1BagStreamSource

            return Ros1BagStreamSource(path)
        from pipeline.sources.rosbag_source import Ros1BagSource

        return Ros1BagSource(path)
    from pipeline.sources.rosbag_source import Ros2BagSource

    folder = path.parent if path.suffix == ".db3" else path
    storage = sorted(folder.glob("*.mcap"))
    if salvage and len(storage) == 1:
        from pipeline.sources.mcap_source import McapSource

        src = McapSource(storage[0], salvage=True)
        src.container = "ros2-bag"
        return src
    return Ros2BagSource(folder)
