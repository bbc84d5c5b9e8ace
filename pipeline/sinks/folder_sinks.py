"""The benchmark submission sinks (folder outputs) by format name, and the pose lookup for Parquet."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.sinks.base import LabelledScan

if TYPE_CHECKING:
    from pipeline.sinks.nuscenes_sink import NuScenesLidarsegSink
    from pipeline.sinks.semantickitti_sink import SemanticKittiSink

#: ``(frame_id, stamp_ns, topic) -> 4x4 or None`` (``pipeline.tf.messages.TfPoses``)
PoseLookup = Callable[[str, int, str], np.ndarray | None]


def open_folder_sink(
    fmt: str, path: Path, *, source: object, labelset: str, overwrite: bool
) -> SemanticKittiSink | NuScenesLidarsegSink:
    """The sink writing ``fmt`` ('semantickitti' or 'nuscenes-lidarseg') into the folder ``path``."""
    if fmt == "semantickitti":
        from pipeline.sinks.semantickitti_sink import SemanticKittiSink

        return SemanticKittiSink(path, source=source, labelset=labelset, overwrite=overwrite)
    from pipeline.sinks.nuscenes_sink import NuScenesLidarsegSink

    return NuScenesLidarsegSink(path, source=source, labelset=labelset, overwrite=overwrite)


def pose_lookup(
    source: object, tf_poses: PoseLookup | None = None
) -> Callable[[LabelledScan], np.ndarray | None]:
    """``scan -> 4x4 or None``: the dataset's stored pose, else the log's TF tree (``tf_poses``)."""

    def pose_for(scan: LabelledScan) -> np.ndarray | None:
        meta_of = getattr(source, "scan_meta", None)
        if meta_of is not None:
            meta = meta_of(scan.record.channel.topic, scan.record.sequence)
            if meta is not None and meta.pose is not None:
                return meta.pose
        if tf_poses is not None:
            return tf_poses(scan.cloud.frame_id, scan.cloud.stamp_ns, scan.record.channel.topic)
        return None

    return pose_for
