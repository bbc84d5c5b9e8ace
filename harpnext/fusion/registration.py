"""Poses by scan registration (KISS-ICP) for logs that carry none.

``ScanOdometry`` feeds each scan to KISS-ICP (Vizzo et al., 2023; the ``kiss-icp`` package, extra
``registration``) and returns the sensor's pose in the first scan's frame, the frame temporal
fusion needs poses in. The voxel size follows the sensor's range as KISS-ICP's own defaults do
(max range / 100). A scan too sparse to register keeps the motion model's prediction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harpnext.errors import InputError


def _kiss_icp(max_range: float, min_range: float) -> Any:
    try:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP
    except ImportError as exc:
        raise InputError(
            "no poses in this log and kiss-icp is not installed to register its scans",
            hint="pip install 'harpnext[registration]'",
        ) from exc
    config = KISSConfig()
    config.data.max_range, config.data.min_range, config.data.deskew = max_range, min_range, False
    config.mapping.voxel_size = max_range / 100.0
    return KissICP(config)


class ScanOdometry:
    """Registers scans in log order; ``pose(xyz)`` is the 4x4 sensor -> first-scan-frame pose."""

    def __init__(self, max_range: float = 100.0, min_range: float = 0.0, min_points: int = 100):
        self._icp = _kiss_icp(max_range, min_range)
        self.min_points = min_points

    def pose(self, xyz: np.ndarray) -> np.ndarray:
        """Register the next scan's (N, 3) points; its pose (a copy)."""
        pts = np.asarray(xyz, dtype=np.float64)[:, :3]
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) < self.min_points:
            self._icp.last_pose = self._icp.last_pose @ self._icp.last_delta
            return np.array(self._icp.last_pose, dtype=np.float64)
        self._icp.register_frame(np.ascontiguousarray(pts), np.zeros(len(pts)))
        return np.array(self._icp.last_pose, dtype=np.float64)
