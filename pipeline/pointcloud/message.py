"""Build ``sensor_msgs/PointCloud2`` messages (ROS 1 or ROS 2 CDR) from structured point arrays.

The one builder of the clouds we make ourselves: the scan-file and dataset sources (so every input
reaches the labeller as the record kind a ROS 2 MCAP carries, and an MCAP output of scan files plays
in Foxglove like a recording), the packet decoders' rotations and the simulator's drive log. The
field list is read off the array's dtype (names, offsets, ROS datatypes); the messages are
serialised by rosbags and the schema text comes from its type store, so a channel's schema matches
what ROS tools expect.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from pipeline.pointcloud.codec import ROS1_POINTCLOUD2, ROS2_POINTCLOUD2, ROS_DATATYPES
from pipeline.records import ChannelInfo, SchemaInfo
from pipeline.typestore import ros_typestore

#: numpy scalar type (without byte order) -> sensor_msgs/PointField datatype
_DATATYPES = {code: datatype for datatype, code in ROS_DATATYPES.items()}


def point_fields(dtype: np.dtype) -> list[tuple[str, int, int]]:
    """(name, byte offset, PointField datatype) of every field of a little-endian structured dtype.

    ``ValueError`` for a field PointField cannot describe (a sub-array, a string, big-endian).
    """
    out: list[tuple[str, int, int]] = []
    for name in dtype.names or ():
        field_dtype, offset = dtype[name], int(dtype.fields[name][1]) if dtype.fields else 0
        code = field_dtype.str[1:]
        if field_dtype.shape != () or code not in _DATATYPES or field_dtype.str[0] == ">":
            raise ValueError(f"point field {name!r} of type {field_dtype.str} has no PointField datatype")
        out.append((name, offset, _DATATYPES[code]))
    return out


def packed(points: np.ndarray) -> np.ndarray:
    """The numeric fields of ``points`` as a packed little-endian structured array (others dropped)."""
    names = [
        n
        for n in points.dtype.names or ()
        if points.dtype[n].shape == () and points.dtype[n].newbyteorder("<").str[1:] in _DATATYPES
    ]
    dtype = np.dtype([(n, points.dtype[n].newbyteorder("<")) for n in names])
    out = np.empty(points.shape[0], dtype=dtype)
    for n in names:
        out[n] = points[n]
    return out


def pointcloud2_message(
    points: np.ndarray,
    *,
    frame_id: str,
    stamp_ns: int,
    ros1: bool = False,
    seq: int = 0,
    is_dense: bool | None = None,
) -> bytes:
    """A PointCloud2 holding ``points`` byte for byte, serialised for ROS 1 (``ros1``) or ROS 2 (CDR).

    ``points``: a little-endian structured array, (N,) for an unorganised cloud (height 1) or
    (H, W) for an organised one; its itemsize is the point step, padding bytes included. ``seq`` is
    the ROS 1 header's sequence number. ``is_dense`` defaults to True for an unorganised cloud and
    False for an organised one (whose missing returns are NaN points).
    """
    height, width = points.shape if points.ndim == 2 else (1, points.shape[0])
    ts = ros_typestore(ros1)
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](
        sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
    )
    header = (
        T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        if ros1
        else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    )
    PF = T["sensor_msgs/msg/PointField"]
    msg = T[ROS2_POINTCLOUD2](
        header=header,
        height=int(height),
        width=int(width),
        fields=[PF(name=n, offset=o, datatype=d, count=1) for n, o, d in point_fields(points.dtype)],
        is_bigendian=False,
        point_step=int(points.dtype.itemsize),
        row_step=int(points.dtype.itemsize * width),
        data=np.ascontiguousarray(points).view(np.uint8).reshape(-1),
        is_dense=height == 1 if is_dense is None else is_dense,
    )
    if ros1:
        return bytes(ts.serialize_ros1(msg, ROS2_POINTCLOUD2))
    return bytes(ts.serialize_cdr(msg, ROS2_POINTCLOUD2))


def pointcloud2_cdr(points: np.ndarray, frame_id: str, stamp_ns: int) -> bytes:
    """CDR bytes of an unorganised PointCloud2 holding every numeric field of ``points``, packed."""
    return pointcloud2_message(packed(points), frame_id=frame_id, stamp_ns=stamp_ns)


@cache
def pointcloud2_schema(ros1: bool = False, schema_id: int = 1) -> SchemaInfo:
    """The PointCloud2 schema as MCAP stores it: ros1msg (``ros1``) or ros2msg text from rosbags."""
    text = ros_typestore(ros1).generate_msgdef(ROS2_POINTCLOUD2, ros_version=1 if ros1 else 2)[0]
    if ros1:
        return SchemaInfo(schema_id, ROS1_POINTCLOUD2, "ros1msg", text.encode())
    return SchemaInfo(schema_id, ROS2_POINTCLOUD2, "ros2msg", text.encode())


def cloud_channel(channel_id: int, topic: str) -> ChannelInfo:
    """A ROS 2 (CDR) PointCloud2 channel on ``topic`` with the schema of id 1."""
    return ChannelInfo(channel_id, topic, "cdr", pointcloud2_schema())
