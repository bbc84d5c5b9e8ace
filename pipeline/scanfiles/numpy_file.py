"""``.npy`` / ``.npz`` scans: an (N, K) float array (columns by ``--fields``, default x, y, z[, intensity])
or a structured array whose field names say what they are (matched without regard to case;
``--fields`` renames them, ``base.header_fields``). In an ``.npz`` the array named ``points``
is used, else the only array."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints, columns_to_records, header_fields, refuse_renames


def _load(path: Path, fmt: str) -> np.ndarray:
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable {fmt} file ({exc})") from None
    if fmt == "npy":
        return loaded
    with loaded:
        keys = list(loaded.keys())
        key = "points" if "points" in keys else (keys[0] if len(keys) == 1 else None)
        if key is None:
            raise InputError(f"{path}: holds {', '.join(keys) or 'no arrays'}; name the scan array 'points'")
        return loaded[key]


def read_numpy(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    data = _load(path, fmt)
    if data.dtype.names:
        points, named = header_fields(data, fields, str(path))
        return ScanPoints(points, fmt, named)
    refuse_renames(fields, str(path))
    if data.ndim != 2 or data.dtype.kind not in "fiu":
        raise InputError(f"{path}: expected an (N, K) numeric array, found shape {data.shape} {data.dtype}")
    names = fields or (("x", "y", "z", "intensity") if data.shape[1] >= 4 else ("x", "y", "z"))
    if not fields and data.shape[1] not in (3, 4):
        raise InputError(f"{path}: {data.shape[1]} columns; pass --fields to say what they are")
    return ScanPoints(
        columns_to_records(data, names, str(path)), fmt, "--fields" if fields else "default layout"
    )
