"""Read ``/tf`` and ``/tf_static`` (tf2_msgs/TFMessage in ROS 1 or ROS 2 encoding) into a ``TfBuffer``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import CorruptLogError
from pipeline.records import MessageRecord
from pipeline.sources import Source, open_source
from pipeline.tf.tree import TfBuffer
from pipeline.typestore import ros_typestore

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")


def is_tf_record(rec: MessageRecord) -> bool:
    """Whether a message is a TF message in an encoding :func:`add_tf_record` reads."""
    return rec.channel.schema_name in TF_TYPES and rec.channel.message_encoding in ("cdr", "ros1")


def add_tf_record(buffer: TfBuffer, rec: MessageRecord) -> bool:
    """Add the transforms of one TF message; False when its bytes do not decode."""
    ros1 = rec.channel.message_encoding == "ros1"
    ts = ros_typestore(ros1)
    msg: Any  # rosbags returns its generated message classes typed as object
    try:
        data = bytes(rec.data)
        if ros1:
            msg = ts.deserialize_ros1(data, "tf2_msgs/msg/TFMessage")
        else:
            msg = ts.deserialize_cdr(data, "tf2_msgs/msg/TFMessage")
    except Exception:  # noqa: BLE001 - rosbags raises assorted errors on malformed bytes
        return False
    static = rec.channel.topic.rstrip("/").endswith("tf_static")
    for tr in msg.transforms:
        st = tr.header.stamp
        stamp = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
        t, q = tr.transform.translation, tr.transform.rotation
        buffer.add(
            tr.header.frame_id, tr.child_frame_id, stamp, (t.x, t.y, t.z), (q.x, q.y, q.z, q.w), static
        )
    return True


def collect_tf(path: str | Path, salvage: bool = False) -> TfBuffer:
    """Every transform of a log, read in one pass over its records (TF messages only are decoded)."""
    buffer = TfBuffer()
    with open_source(path, salvage=salvage) as source:
        try:
            for rec in source.records():
                if isinstance(rec, MessageRecord) and is_tf_record(rec):
                    add_tf_record(buffer, rec)
        except CorruptLogError:
            if not salvage:
                raise
    return buffer


class TfPoses:
    """``(frame_id, stamp_ns, topic) -> 4x4 or None``: the sensor frame in the log's fixed frame.

    The fixed frame is the root of the sensor frame's tree (``map``, ``odom`` ...). A topic whose
    frame does not connect (no TF, or stamps outside the transforms) gets null poses and one warning.
    """

    def __init__(self, buffer: TfBuffer, note: Callable[[str], None]):
        self.buffer = buffer
        self.note = note
        self.warned: set[str] = set()

    def __call__(self, frame_id: str, stamp_ns: int, topic: str) -> np.ndarray | None:
        fixed = self.buffer.root(frame_id)
        pose = None
        if fixed != frame_id.lstrip("/"):
            found = self.buffer.lookup(fixed, frame_id, stamp_ns)
            pose = None if found is None else found[0]
        if pose is None and topic not in self.warned:
            self.warned.add(topic)
            frames = ", ".join(self.buffer.frames) or "none"
            self.note(
                f"warning: {topic}: no TF from frame {frame_id!r} to a fixed frame at the scan stamps "
                f"(TF frames: {frames}); its pose column is null"
            )
        return pose


def tf_poses_for(
    source: Source, path: str | Path, salvage: bool, note: Callable[[str], None]
) -> TfPoses | None:
    """The pose lookup for a log source (one extra pass reading its TF); None for scan/dataset inputs."""
    if source.container in ("scan-files", "dataset", "scan-parquet"):
        return None
    return TfPoses(collect_tf(path, salvage), note)
