"""Wrap a structured point array as a ROS 2 ``sensor_msgs/msg/PointCloud2`` message (CDR, via rosbags).

The scan-file and dataset sources use it so that every input reaches the labeller as the same
record kind a ROS 2 MCAP carries: the label job, its sinks and ``info`` need no second code path,
and an MCAP output of scan files plays in Foxglove like a recording.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pipeline.pointcloud import ROS2_POINTCLOUD2
from pipeline.sources.records import ChannelInfo, SchemaInfo

_DATATYPES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@lru_cache(maxsize=1)
def pointcloud2_schema() -> SchemaInfo:
    """The ros2msg schema of sensor_msgs/msg/PointCloud2 (schema id 1)."""
    text = _typestore().generate_msgdef(ROS2_POINTCLOUD2, ros_version=2)[0]
    return SchemaInfo(1, ROS2_POINTCLOUD2, "ros2msg", text.encode())


def cloud_channel(channel_id: int, topic: str) -> ChannelInfo:
    return ChannelInfo(channel_id, topic, "cdr", pointcloud2_schema())


def packed(points: np.ndarray) -> np.ndarray:
    """The numeric fields of ``points`` as a packed little-endian structured array (others dropped)."""
    names = [
        n
        for n in points.dtype.names
        if points.dtype[n].shape == () and points.dtype[n].newbyteorder("<").str[1:] in _DATATYPES
    ]
    dtype = np.dtype([(n, points.dtype[n].newbyteorder("<")) for n in names])
    out = np.empty(points.shape[0], dtype=dtype)
    for n in names:
        out[n] = points[n]
    return out


def pointcloud2_cdr(points: np.ndarray, frame_id: str, stamp_ns: int) -> bytes:
    """CDR bytes of an unorganised PointCloud2 holding every numeric field of ``points``."""
    ts = _typestore()
    rec = packed(points)
    T = ts.types
    fields = [
        T["sensor_msgs/msg/PointField"](
            name=n,
            offset=int(rec.dtype.fields[n][1]),
            datatype=_DATATYPES[rec.dtype[n].str[1:]],
            count=1,
        )
        for n in rec.dtype.names
    ]
    msg = T[ROS2_POINTCLOUD2](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](
                sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
            ),
            frame_id=frame_id,
        ),
        height=1,
        width=int(rec.shape[0]),
        fields=fields,
        is_bigendian=False,
        point_step=int(rec.dtype.itemsize),
        row_step=int(rec.dtype.itemsize * rec.shape[0]),
        data=rec.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    return bytes(ts.serialize_cdr(msg, ROS2_POINTCLOUD2))
