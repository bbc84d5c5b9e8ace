"""A :class:`Rotation` as a ``sensor_msgs/PointCloud2`` message in ROS 1 or ROS 2 (CDR) serialisation.

Fields: x, y, z, intensity (float32), ring (uint16), time (float32, seconds since the header
stamp), 24 bytes a point. The message and its schema are built by ``pipeline.pointcloud.message``.
"""

from __future__ import annotations

import numpy as np

from pipeline.packets.base import Rotation
from pipeline.pointcloud.message import pointcloud2_message
from pipeline.pointcloud.message import pointcloud2_schema as message_schema
from pipeline.records import SchemaInfo

POINT_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 20],
        "itemsize": 24,
    }
)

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
    """Serialise ``rot`` as PointCloud2 (H x W: organised when H > 1); encoding 'ros1' or 'cdr'."""
    return pointcloud2_message(
        point_bytes(rot).reshape(rot.shape),
        frame_id=frame_id,
        stamp_ns=rot.stamp_ns,
        ros1=message_encoding == "ros1",
        seq=seq,
    )


def pointcloud2_schema(message_encoding: str) -> SchemaInfo:
    """The PointCloud2 schema for a synthetic channel: ros1msg for 'ros1', ros2msg for 'cdr'."""
    return message_schema(message_encoding == "ros1", _SCHEMA_IDS[message_encoding])
