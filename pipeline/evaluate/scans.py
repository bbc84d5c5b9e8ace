"""Ground truth of scan files, from one of two places:

- a SemanticKITTI ``sequences/XX/labels/NNNNNN.label`` next to ``velodyne/NNNNNN.bin`` (uint32,
  lower 16 bits the raw semantic id; SemanticKITTI weights only);
- the scan's own ``label`` field (a structured ``.npy``/``.npz``, a PCD or PLY with a ``label``
  field): class ids of the weights' label set, 255 = ignore, as in a log's ``T/ground_truth`` cloud.

A ``.label`` file beside the scan wins over its field. nuScenes lidarseg truth is not reachable from
a bare sweep file (its file is named by a token): convert the dataset and evaluate that.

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

LABEL_FIELD = "label"


def label_file_for(path: Path) -> Path:
    """``.../velodyne/000123.bin`` -> ``.../labels/000123.label``."""
    return path.parent.parent / "labels" / (path.name.split(".")[0] + ".label")


def _network_input(pts: np.ndarray, preset: Preset) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity in the preset's scale (0..1 or 0..255 sources)."""
    out = np.zeros((pts.shape[0], 4), dtype=np.float32)
    for k, axis in enumerate("xyz"):
        out[:, k] = pts[axis]
    name = find_intensity(pts.dtype.names or ())
    if name is not None:
        raw = pts[name].astype(np.float32)
        finite = raw[np.isfinite(raw)]
        source_max = 1.0 if finite.size == 0 or (finite.min() >= 0 and finite.max() <= 1) else 255.0
        out[:, 3] = raw * np.float32(preset.intensity_max / source_max)
    return out


def _kitti_truth(path: Path, n: int, preset: Preset) -> np.ndarray:
    """Class ids from the ``.label`` file beside ``path`` (raw SemanticKITTI ids mapped)."""
    if preset.labelset != "semantickitti19":
        raise InputError(
            f"{label_file_for(path)}: SemanticKITTI .label files score SemanticKITTI weights; "
            f"these weights predict {preset.labelset}"
        )
    labels = np.fromfile(label_file_for(path), dtype="<u4")
    if labels.shape[0] != n:
        raise InputError(f"{label_file_for(path)}: {labels.shape[0]} labels for {n} points")
    table: np.ndarray = get_labelset(preset.labelset).lookup_table()
    return table[labels & 0xFFFF]


def _field_truth(path: Path, values: np.ndarray, preset: Preset) -> np.ndarray:
    """The scan's ``label`` field as uint8 class ids; ids outside the label set are refused."""
    if values.dtype.kind not in "iu":
        raise InputError(f"{path}: the {LABEL_FIELD} field is {values.dtype}; class ids are integers")
    ok = ((values >= 0) & (values < preset.num_classes)) | (values == preset.ignore_index)
    if not ok.all():
        bad = np.unique(values[~ok])[:5].tolist()
        raise InputError(
            f"{path}: {LABEL_FIELD} holds {bad}, not class ids of {preset.labelset} "
            f"(0..{preset.num_classes - 1}, {preset.ignore_index} = ignore)",
            hint="raw SemanticKITTI ids belong in a labels/NNNNNN.label file beside velodyne/",
        )
    return values.astype(np.uint8)


def scan_file_pairs(
    spec: str | Path, preset: Preset, fields: str | None = None
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(points, truth) for every scan file with ground truth (a ``.label`` beside it, else its own
    ``label`` field); scans with neither are passed over, and none at all is refused."""
    names = parse_fields(fields)
    found = False
    for path in scan_paths(spec):
        pts = read_scan_file(path, fields=names).points
        if label_file_for(path).is_file():
            truth = _kitti_truth(path, pts.shape[0], preset)
        elif LABEL_FIELD in (pts.dtype.names or ()):
            truth = _field_truth(path, pts[LABEL_FIELD], preset)
        else:
            continue
        found = True
        yield _network_input(pts, preset), truth
    if not found:
        raise InputError(
            f"{spec}: no scan file has ground truth (a labels/NNNNNN.label beside its velodyne/ folder, "
            f"or a {LABEL_FIELD} field)"
        )
