"""Headerless float32 scans: KITTI / SemanticKITTI ``.bin`` (x, y, z, remission) and nuScenes
``.pcd.bin`` (x, y, z, intensity, ring). The file does not say its layout, so ``--fields`` may."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints, columns_to_records, refuse_renames

DEFAULT_FIELDS = {
    "kitti-bin": ("x", "y", "z", "intensity"),
    "nuscenes-bin": ("x", "y", "z", "intensity", "ring"),
}


def read_raw_bin(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    refuse_renames(fields, str(path))
    names = fields or DEFAULT_FIELDS[fmt]
    try:
        size = path.stat().st_size
        point = 4 * len(names)
        if size % point:  # np.fromfile would drop the stray bytes without a word
            raise InputError(
                f"{path}: {size} bytes is not a whole number of {len(names)}-float32 points "
                f"({','.join(names)}, {point} bytes each: {size % point} bytes left over); "
                "pass --fields with the file's layout"
            )
        flat = np.fromfile(path, dtype="<f4")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    records = columns_to_records(flat.reshape(-1, len(names)), names, str(path))
    if "ring" in names:
        records = _with_ring(records, records["ring"])
    return ScanPoints(records, fmt, "--fields" if fields else "default layout")


def _with_ring(records: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Store ``ring`` as uint16 (a beam index) when every value is a whole number in range."""
    if ring.size and (ring < 0).any() | (ring > 65535).any() | (ring != np.round(ring)).any():
        return records
    names = records.dtype.names or ()
    dtype = [(n, "<u2" if n == "ring" else "<f4") for n in names]
    out = np.empty(records.shape[0], dtype=dtype)
    for n in names:
        out[n] = records[n]
    return out
