"""Annotated PCD files back: points in file order and the class ids of their ``label`` field.

Annotation tools write PCD as ascii, binary or binary_compressed, keep or drop the other fields and
may widen the label type (U1 to U4, I4, F4); all of that reads the same here. A file whose header
promises more points than its data holds is truncated, and says so. Label values are class ids of
the label set; 255 (our export's ignore), -1 and 0xFFFFFFFF (the usual "unlabelled" of 32-bit
label fields) stay ignore (255); anything else outside the class set is refused with the values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError

LABEL_FIELD = "label"
_IGNORE_VALUES = (IGNORE_INDEX, -1, 0xFFFFFFFF)


@dataclass(frozen=True)
class PcdCloud:
    """One PCD file's points: xyz (N, 3) float32, raw intensity (N,) or None, label values or None."""

    path: Path
    xyz: np.ndarray
    intensity: np.ndarray | None
    label_values: np.ndarray | None  # the label field as stored (any integer or float type)


def read_pcd_cloud(path: Path) -> PcdCloud:
    """The points of a PCD file in file order; InputError naming the file when it is unreadable,
    truncated or without x, y, z."""
    from pypcd4 import PointCloud

    try:
        cloud = PointCloud.from_path(path)
    except Exception as exc:  # noqa: BLE001 - pypcd4 raises bare ValueError/struct/lzf errors
        raise InputError(f"{path}: not a readable PCD file, or truncated ({exc})") from None
    data = cloud.pc_data
    promised = int(cloud.metadata.points)
    if len(data) != promised:
        raise InputError(f"{path}: truncated: the header says {promised} points, the data holds {len(data)}")
    names = data.dtype.names or ()
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise InputError(f"{path}: no {', '.join(missing)} field (fields: {' '.join(names)})")
    xyz = np.stack([data[c] for c in ("x", "y", "z")], axis=1).astype(np.float32)
    intensity = data["intensity"].astype(np.float32) if "intensity" in names else None
    labels = np.asarray(data[LABEL_FIELD]) if LABEL_FIELD in names else None
    return PcdCloud(path, xyz, intensity, labels)


def class_ids(values: np.ndarray, num_classes: int, where: str) -> np.ndarray:
    """Label values as uint8 class ids (255 = ignore); InputError listing values outside the class set."""
    v = np.asarray(values)
    if v.dtype.kind == "f":
        if not np.isfinite(v).all() or (v != np.round(v)).any():
            raise InputError(f"{where}: label values that are not whole numbers")
        v = v.astype(np.int64)
    v = v.astype(np.int64)
    ignore = np.isin(v, _IGNORE_VALUES)
    bad = ~ignore & ((v < 0) | (v >= num_classes))
    if bad.any():
        shown = ", ".join(str(int(x)) for x in np.unique(v[bad])[:8])
        raise InputError(
            f"{where}: label ids outside the class set 0..{num_classes - 1} (255 = ignore): "
            f"{shown} on {int(bad.sum())} points"
        )
    out = v.astype(np.uint8)
    out[ignore] = IGNORE_INDEX
    return out
