"""Labelled scans for the sink tests, built without the network: a real ROS 2 PointCloud2 message
(the record a scan-file or dataset source yields), decoded by the real codec."""

from __future__ import annotations

import numpy as np

from pipeline.pointcloud import codec_for, xyz_intensity
from pipeline.pointcloud.message import cloud_channel, pointcloud2_cdr
from pipeline.records import MessageRecord
from pipeline.sinks.base import LabelledScan


def cloud_points(n: int, seed: int = 0, extra: dict[str, str] | None = None) -> np.ndarray:
    """(n,) structured x, y, z, intensity float32 points, plus ``extra`` fields (name -> dtype)."""
    rng = np.random.default_rng(seed)
    extra = extra or {}
    pts = np.zeros(n, dtype=[(c, "<f4") for c in ("x", "y", "z", "intensity")] + list(extra.items()))
    for c in ("x", "y", "z"):
        pts[c] = rng.uniform(-20, 20, n)
    pts["intensity"] = rng.uniform(0, 1, n)
    for name, dt in extra.items():
        pts[name] = rng.integers(0, 1000, n).astype(dt) if np.dtype(dt).kind in "ui" else rng.uniform(0, 1, n)
    return pts


def labelled_scan(
    labels,
    *,
    topic: str = "/points",
    channel_id: int = 1,
    sequence: int = 0,
    frame_index: int = 0,
    log_time: int = 1_000_000_000,
    publish_time: int = 1_000_000_007,
    stamp_ns: int = 1_700_000_000_123_456_789,
    frame_id: str = "lidar",
    points: np.ndarray | None = None,
    scores=None,
    entropy=None,
    mean_score: float | None = None,
    low_score_share: float | None = None,
) -> LabelledScan:
    """A LabelledScan of ``len(labels)`` points (``points`` structured, default ``cloud_points``)."""
    labels = np.asarray(labels, dtype=np.uint8)
    n = labels.shape[0]
    points = cloud_points(n, seed=sequence) if points is None else points
    channel = cloud_channel(channel_id, topic)
    record = MessageRecord(
        channel, log_time, publish_time, sequence, pointcloud2_cdr(points, frame_id, stamp_ns)
    )
    codec = codec_for(channel.schema.name, channel.schema.encoding, channel.schema.data, "cdr")
    cloud = codec.decode(record.data)
    scores = np.linspace(0, 1, n, dtype=np.float32) if scores is None else np.asarray(scores, np.float32)
    return LabelledScan(
        record,
        cloud,
        codec,
        xyz_intensity(cloud, "intensity", 255.0),
        labels,
        scores,
        frame_index,
        entropy=entropy,
        mean_score=mean_score,
        low_score_share=low_score_share,
    )
