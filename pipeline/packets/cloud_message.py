"""A :class:`Rotation` as a ``sensor_msgs/PointCloud2`` message in ROS 1 or ROS 2 (CDR) serialisation.

Fields: x, y, z, intensity (float32), ring (uint16), time (float32, seconds since the header
stamp), 24 bytes a point. Messages are serialised by rosbags; the schema text comes from its type
store too, so the channel's schema matches what ROS tools expect.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from pipeline.packets.base import Rotation
from pipeline.packets.messages import serialize, typestore
from pipeline.sources.records import SchemaInfo

POINT_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 20],
        "itemsize": 24,
    }
)
_FIELDS = (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4), ("time", 20, 7))
PC2 = "sensor_msgs/msg/PointCloud2"

# synthetic schemas get ids no real log uses (sources number theirs from 0 or 1 upwards)
_SCHEMA_IDS = {"ros1": -1, "cdr": -2}


def point_bytes(rot: Rotation) -> np.ndarray:
    """The (H*W,) structured point array of a rotation."""
    h, w = rot.shape
    pts = np.zeros(h * w, dtype=POINT_DTYPE)
    xyz = rot.xyz.reshape(-1, 3)
    pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pts["intensity"] = rot.intensity.reshape(-1)
    pts["ring"] = rot.ring.reshape(-1)
    pts["time"] = rot.time.reshape(-1)
    return pts


def encode_pointcloud2(rot: Rotation, *, frame_id: str, message_encoding: str, seq: int = 0) -> bytes:
    """Serialise ``rot`` as PointCloud2; ``message_encoding`` 'ros1' or 'cdr'."""
    ros1 = message_encoding == "ros1"
    ts = typestore(ros1)
    T = ts.types
    h, w = rot.shape
    stamp = T["builtin_interfaces/msg/Time"](sec=rot.stamp_ns // 10**9, nanosec=rot.stamp_ns % 10**9)
    header = (
        T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        if ros1
        else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    )
    PF = T["sensor_msgs/msg/PointField"]
    msg = T[PC2](
        header=header,
        height=h,
        width=w,
        fields=[PF(name=n, offset=o, datatype=d, count=1) for n, o, d in _FIELDS],
        is_bigendian=False,
        point_step=POINT_DTYPE.itemsize,
        row_step=POINT_DTYPE.itemsize * w,
        data=point_bytes(rot).view(np.uint8),
        is_dense=bool(h == 1),
    )
    return serialize(msg, PC2, message_encoding)


@cache
def pointcloud2_schema(message_encoding: str) -> SchemaInfo:
    """The PointCloud2 schema for a synthetic channel: ros1msg for 'ros1', ros2msg for 'cdr'."""
    ros1 = message_encoding == "ros1"
    text = typestore(ros1).generate_msgdef(PC2, ros_version=1 if ros1 else 2)[0]
    name = "sensor_msgs/PointCloud2" if ros1 else PC2
    return SchemaInfo(_SCHEMA_IDS[message_encoding], name, "ros1msg" if ros1 else "ros2msg", text.encode())
