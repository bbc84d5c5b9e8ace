"""Ground truth beside scan files: SemanticKITTI ``sequences/XX/labels/NNNNNN.label`` next to
``velodyne/NNNNNN.bin`` (uint32, lower 16 bits the raw semantic id). nuScenes lidarseg truth is not
reachable from a bare sweep file (its file is named by a token): convert the dataset and evaluate that.

``scan_file_pairs`` yields (points (N,4) in the preset's intensity scale, truth (N,) class ids) for
``harpnext.evaluation.evaluate.evaluate_pairs``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from harpnext.presets import Preset
from pipeline.pointcloud import find_intensity
from pipeline.scanfiles import read_scan_file
from pipeline.scanfiles.base import parse_fields
from pipeline.sources.scan_files import scan_paths


def label_file_for(path: Path) -> Path:
    """``.../velodyne/000123.bin`` -> ``.../labels/000123.label``."""
    return path.parent.parent / "labels" / (path.name.split(".")[0] + ".label")


def scan_file_pairs(
    spec: str | Path, preset: Preset, fields: str | None = None
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(points, truth) for every scan file that has a SemanticKITTI ``.label`` beside it."""
    if preset.labelset != "semantickitti19":
        raise InputError(
            "scan files are scored against SemanticKITTI .label files; "
            f"these weights predict {preset.labelset}"
        )
    table = get_labelset(preset.labelset).lookup_table()
    names = parse_fields(fields)
    paths = [p for p in scan_paths(spec) if label_file_for(p).is_file()]
    if not paths:
        raise InputError(f"{spec}: no scan file has a labels/NNNNNN.label beside its velodyne/ folder")
    for path in paths:
        scan = read_scan_file(path, fields=names)
        pts = scan.points
        out = np.zeros((pts.shape[0], 4), dtype=np.float32)
        for k, axis in enumerate("xyz"):
            out[:, k] = pts[axis]
        name = find_intensity(pts.dtype.names or ())
        if name is not None:
            raw = pts[name].astype(np.float32)
            finite = raw[np.isfinite(raw)]
            source_max = 1.0 if finite.size == 0 or (finite.min() >= 0 and finite.max() <= 1) else 255.0
            out[:, 3] = raw * np.float32(preset.intensity_max / source_max)
        labels = np.fromfile(label_file_for(path), dtype="<u4")
        if labels.shape[0] != out.shape[0]:
            raise InputError(f"{label_file_for(path)}: {labels.shape[0]} labels for {out.shape[0]} points")
        yield out, table[labels & 0xFFFF]
