"""The packet message types we decode, and their (de)serialisation through rosbags' type store.

The ROS 2 sample bags carry no message definitions, so the definitions of the packet types are
kept here (they are fixed by the drivers: velodyne_msgs, ouster_ros / ouster_sensor_msgs).
"""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING, Any

from pipeline.typestore import ros_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

VELODYNE_SCAN = ("velodyne_msgs/VelodyneScan", "velodyne_msgs/msg/VelodyneScan")
OUSTER_PACKET = (
    "ouster_ros/PacketMsg",
    "ouster_ros/msg/PacketMsg",
    "ouster_sensor_msgs/msg/PacketMsg",
    "ouster_msgs/msg/PacketMsg",
)
STRING = ("std_msgs/String", "std_msgs/msg/String")
#: packet messages of other vendors' drivers, recognised so that they are named, not decoded
UNDECODED_PACKETS = {
    "pandar_msgs/msg/PandarScan": "Hesai",
    "pandar_msgs/msg/PandarPacket": "Hesai",
    "hesai_ros_driver/msg/UdpFrame": "Hesai",
    "hesai_ros_driver/msg/UdpPacket": "Hesai",
    "hesai_lidar/msg/PandarScan": "Hesai",
    "nebula_msgs/msg/NebulaPackets": "nebula (Hesai, Robosense, ...)",
    "rslidar_msgs/msg/rslidarScan": "Robosense",
    "rslidar_msg/msg/RslidarPacket": "Robosense",
    "livox_ros_driver/msg/CustomMsg": "Livox",
    "livox_ros_driver2/msg/CustomMsg": "Livox",
}

_VELODYNE_PACKET_DEF = "builtin_interfaces/Time stamp\nuint8[1206] data\n"
_VELODYNE_SCAN_DEF = "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n"
_OUSTER_PACKET_DEF = "uint8[] buf\n"
#: bytes in an Ouster IMU packet (every firmware and profile)
OUSTER_IMU_PACKET_SIZE = 48


def packet_kind(schema_name: str) -> str | None:
    """'velodyne' or 'ouster' for a packet message type, else None."""
    if schema_name in VELODYNE_SCAN:
        return "velodyne"
    if schema_name in OUSTER_PACKET:
        return "ouster"
    return None


def undecoded_packets(schema_name: str) -> str | None:
    """Why a packet message type that is not decoded here is not, naming its vendor; None for others."""
    name = _ros2_name(schema_name)
    vendor = UNDECODED_PACKETS.get(name)
    if vendor is None:
        return None
    return (
        f"{name} messages are {vendor} packets, which harpnext does not decode (it decodes Velodyne "
        "VelodyneScan and Ouster PacketMsg packets); record the driver's sensor_msgs/PointCloud2 instead"
    )


def is_packet_schema(schema_name: str) -> bool:
    return packet_kind(schema_name) is not None


def is_ouster_imu_packet(data: bytes | memoryview, schema_name: str, message_encoding: str) -> bool:
    """Whether an Ouster ``PacketMsg`` message carries an IMU packet rather than lidar data.

    ouster-ros records both in the same message type (``/os_node/imu_packets`` beside
    ``/os_node/lidar_packets``); an IMU packet is 48 bytes in every firmware and profile, a lidar
    packet kilobytes, so the size tells them apart without the SDK or the sensor metadata.
    """
    if packet_kind(schema_name) != "ouster" or len(data) > 4 * OUSTER_IMU_PACKET_SIZE:
        return False
    raw = bytes(data)
    if message_encoding == "ros1":  # uint8[] buf: a little-endian uint32 length, then the bytes
        head, little = raw[:4], True
    else:  # CDR: a 4-byte encapsulation header (byte 1 odd: little-endian), then the same
        head, little = raw[4:8], len(raw) > 1 and bool(raw[1] & 1)
    size = int.from_bytes(head, "little" if little else "big")
    return len(head) == 4 and size == OUSTER_IMU_PACKET_SIZE


def is_string_schema(schema_name: str) -> bool:
    return schema_name in STRING


@cache
def typestore(ros1: bool) -> Typestore:
    """The shared type store (ROS 1 Noetic or ROS 2 Humble) with the packet types registered in it."""
    from rosbags.typesys import get_types_from_msg

    ts = ros_typestore(ros1)
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(_VELODYNE_PACKET_DEF, "velodyne_msgs/msg/VelodynePacket"))
    types.update(get_types_from_msg(_VELODYNE_SCAN_DEF, "velodyne_msgs/msg/VelodyneScan"))
    for name in ("ouster_ros/msg/PacketMsg", "ouster_sensor_msgs/msg/PacketMsg"):
        types.update(get_types_from_msg(_OUSTER_PACKET_DEF, name))
    ts.register(types)
    return ts


def _ros2_name(schema_name: str) -> str:
    parts = schema_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else schema_name


def deserialize(data: bytes | memoryview, schema_name: str, message_encoding: str) -> Any:
    """One message as rosbags' dataclass; ``message_encoding`` 'ros1' or 'cdr'."""
    name = _ros2_name(schema_name)
    if name == "ouster_msgs/msg/PacketMsg":
        name = "ouster_sensor_msgs/msg/PacketMsg"
    if message_encoding == "ros1":
        return typestore(True).deserialize_ros1(bytes(data), name)
    return typestore(False).deserialize_cdr(bytes(data), name)


def serialize(msg: object, typename: str, message_encoding: str) -> bytes:
    """The inverse of :func:`deserialize`."""
    if message_encoding == "ros1":
        return bytes(typestore(True).serialize_ros1(msg, typename))
    return bytes(typestore(False).serialize_cdr(msg, typename))
