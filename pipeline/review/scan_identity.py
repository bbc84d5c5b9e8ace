"""How an exported scan stays traceable: the identity written beside its files, checked on return.

The export's ``review.json`` lists every exported scan by its file name (``<log>__<topic>__<log time
ns>``) with its topic and log time; :func:`identity_fields` adds what ``harpnext convert annotations``
needs to put the annotated scan back where it came from: the header stamp, the sensor frame, the
pose where known, the intensity scale the network saw (raw values in the PCD times this give the
training scale), a digest of the exported labels, the point count and a sample of points at fixed
indices. :func:`order_problem` compares a returned cloud with that sample, so a file whose points
were dropped, added or reordered by an annotation tool is refused rather than paired with the
wrong labels.
"""

from __future__ import annotations

import hashlib
import re
from typing import Any

import numpy as np

CHECK_POINTS = 128  # points sampled at fixed indices for the order check
# ascii PCD writers keep 6 to 9 significant digits: agree within a millimetre and 1e-5 relative
_ATOL, _RTOL = 1e-3, 1e-5
_SCALE = re.compile(r" x ([0-9.eE+-]+)")


def check_indices(n: int) -> np.ndarray:
    """The indices of the sampled points of an ``n``-point scan: evenly spread, first and last included."""
    return np.unique(np.linspace(0, max(n - 1, 0), min(n, CHECK_POINTS)).round().astype(np.int64))


def labels_digest(labels: np.ndarray) -> str:
    """SHA-256 of a scan's class ids as uint8: tells labels handed back unchanged from edited ones."""
    return hashlib.sha256(np.ascontiguousarray(labels, dtype=np.uint8).tobytes()).hexdigest()


def identity_fields(
    xyz: np.ndarray,
    labels: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str,
    intensity_scale: float | None,
    pose: np.ndarray | None = None,
) -> dict[str, Any]:
    """The identity of one scan as JSON-ready values (added to its ``review.json`` entry);
    ``labels`` are the exported (predicted) class ids, kept as a digest."""
    xyz = np.asarray(xyz, dtype=np.float32)
    idx = check_indices(len(xyz))
    return {
        "stamp_ns": int(stamp_ns),
        "frame_id": str(frame_id),
        "pose": None if pose is None else np.asarray(pose, np.float64).reshape(16).tolist(),
        "intensity_scale": intensity_scale,
        "points": len(xyz),
        "predicted_sha256": labels_digest(labels),
        "check": {"index": idx.tolist(), "xyz": xyz[idx].astype(np.float64).round(5).tolist()},
    }


def order_problem(entry: dict[str, Any], xyz: np.ndarray) -> str | None:
    """What is wrong with a returned cloud's points against its identity, or None when they agree.

    Entries without a count or a sample (exports older than this check) pass."""
    n = entry.get("points")
    if n is not None and int(n) != len(xyz):
        return f"point count changed: {len(xyz)} points, the export had {int(n)}"
    check = entry.get("check")
    if not check:
        return None
    idx = np.asarray(check["index"], dtype=np.int64)
    want = np.asarray(check["xyz"], dtype=np.float64).reshape(-1, 3)
    got = np.asarray(xyz, dtype=np.float64)[idx]
    bad = ~np.isclose(got, want, atol=_ATOL, rtol=_RTOL).all(axis=1)
    if bad.any():
        first = int(idx[np.argmax(bad)])
        return f"point order changed: point {first} is not the exported point {first}"
    return None


def intensity_scale_of(rule: str | None) -> float | None:
    """The factor of a label job's intensity rule (``intensity 0..1 x 255 -> 0..255``: 255);
    0 for ``none (0)``; None when the rule is unknown."""
    if not rule:
        return None
    if rule.startswith("none"):
        return 0.0
    m = _SCALE.search(rule)
    try:
        return float(m.group(1)) if m else None
    except ValueError:
        return None
