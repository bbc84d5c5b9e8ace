"""``open_source``: the source for a path, picked by its container (see ``containers``)."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import CorruptLogError
from pipeline.sources.base import Source
from pipeline.sources.containers import detect_container


def open_source(path: str | Path, salvage: bool = False, sensor_metadata: str | Path | None = None) -> Source:
    """Open a log read-only with the source for its container.

    A pcap of LiDAR packets is decoded into clouds (``pcap_source``); an Ouster pcap needs its
    metadata JSON: ``sensor_metadata``, else ``<name>.json`` beside it.

    With ``salvage``, a bag whose index or summary is damaged is read front to back instead:
    a ROS 1 bag chunk by chunk, a ROS 2 bag's single MCAP storage file as a stream.
    """
    path = Path(path)
    kind = detect_container(path)
    if kind == "mcap":
        from pipeline.sources.mcap_source import McapSource

        return McapSource(path)
    if kind == "pcap":
        from pipeline.sources.pcap_source import PcapSource

        return PcapSource(path, sensor_metadata=sensor_metadata)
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
