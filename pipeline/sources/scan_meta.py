"""What a scan-file or dataset source knows about each scan beyond its points.

The benchmark sinks need it (the SemanticKITTI sequence and file stem, the nuScenes lidar token)
and so does evaluation (a dataset scan's ground truth). A source that has it exposes
``scan_meta(topic, index)``; log sources have none.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class ScanMeta:
    sequence: str  # SemanticKITTI sequence ("08"), dataset sequence, or the file's folder name
    stem: str  # the file name without its suffix ("000123"), or the frame index as 6 digits
    path: Path | None = None  # the scan file, when there is one
    split: str | None = None  # dataset split
    token: str | None = None  # nuScenes lidar sample_data token
    labels: np.ndarray | None = None  # ground truth (label-set ids), for evaluation
    pose: np.ndarray | None = None  # sensor-to-world 4x4


@runtime_checkable
class ScanMetaSource(Protocol):
    """A source that knows each scan's :class:`ScanMeta` (scan files, datasets); ``isinstance`` checks it."""

    def scan_meta(self, topic: str, index: int) -> ScanMeta | None: ...


def kitti_sequence(path: Path) -> str | None:
    """``.../sequences/08/velodyne/000123.bin`` -> ``"08"`` (None outside that layout)."""
    parts = path.parts
    if len(parts) >= 4 and parts[-2] == "velodyne" and parts[-4] == "sequences":
        return parts[-3]
    return None
