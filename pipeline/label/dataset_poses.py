"""The poses a dataset input stores, for ``--temporal``: scan-schema Parquet and SemanticKITTI folders.

A converted dataset or scan-schema Parquet file carries a ``pose`` column (sensor -> world 4x4,
``DatasetSource`` puts it in each scan's ``ScanMeta``). A SemanticKITTI sequence folder
(``sequences/NN/velodyne/*.bin``) has ``poses.txt`` (camera poses) and ``calib.txt`` (``Tr``,
velodyne -> camera) beside ``velodyne/``; the LiDAR pose of scan ``i`` is ``inv(Tr) · P_i · Tr``
(``pipeline.convert.semantickitti.lidar_poses``), read once per sequence, only when asked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.sources.scan_meta import ScanMetaSource, kitti_sequence


def kitti_sequence_poses(folder: Path) -> np.ndarray | None:
    """(K, 4, 4) LiDAR poses of the sequence ``folder`` (None without poses.txt and calib.txt)."""
    from pipeline.convert.semantickitti import lidar_poses

    poses, calib = folder / "poses.txt", folder / "calib.txt"
    if not (poses.is_file() and calib.is_file()):
        return None
    return lidar_poses(poses, calib)


class DatasetPoses:
    """``(topic, index) -> 4x4 sensor -> world, or None``: the pose the input stores for that scan."""

    def __init__(self, source: ScanMetaSource):
        self.source = source
        self._kitti: dict[Path, np.ndarray | None] = {}

    def __call__(self, topic: str, index: int) -> np.ndarray | None:
        meta = self.source.scan_meta(topic, index)
        if meta is None:
            return None
        if meta.pose is not None:
            return meta.pose
        if meta.path is None or kitti_sequence(meta.path) is None:
            return None
        return self._kitti_pose(meta.path)

    def _kitti_pose(self, path: Path) -> np.ndarray | None:
        folder = path.parent.parent
        if folder not in self._kitti:
            self._kitti[folder] = kitti_sequence_poses(folder)
        poses = self._kitti[folder]
        try:
            frame = int(path.name.split(".")[0])
        except ValueError:
            return None
        return poses[frame] if poses is not None and 0 <= frame < len(poses) else None
