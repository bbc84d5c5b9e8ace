"""Raw LiDAR packets -> one point cloud per full rotation, through the vendors' own libraries.

``velodyne`` decodes ``velodyne_msgs/VelodyneScan`` messages and Velodyne pcap packets with
``velodyne-decoder``; ``ouster`` assembles ``PacketMsg`` / pcap lidar packets with ``ouster-sdk``.
Both return :class:`~pipeline.packets.base.Rotation` arrays; ``assembler.ScanAssembler`` turns the
packet messages of a log into synthetic ``sensor_msgs/PointCloud2`` records the label job labels
like any other cloud. Neither library is imported until a packet topic is met (optional extras).
"""

from pipeline.packets.base import MissingExtraError, Rotation, SensorDescription
from pipeline.packets.messages import is_packet_schema, packet_kind

__all__ = ["MissingExtraError", "Rotation", "SensorDescription", "is_packet_schema", "packet_kind"]
