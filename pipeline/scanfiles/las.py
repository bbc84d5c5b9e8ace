"""LAS / LAZ files through ``laspy`` (LAZ decompressed by ``lazrs``).

Coordinates are the scaled x, y, z of the file (float64 there, float32 here: a scan in its sensor
frame, as the network expects, not a georeferenced map). LAS intensity is 16-bit by the
specification, so it is divided by 65535 to 0..1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints


def read_las(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    import laspy

    if fields:
        raise InputError(f"{path}: a LAS header names its own fields; drop --fields")
    try:
        las = laspy.read(path)
    except Exception as exc:  # noqa: BLE001 - laspy raises LaspyException, ValueError, lazrs errors
        raise InputError(f"{path}: not a readable LAS/LAZ file ({exc.__class__.__name__}: {exc})") from None
    n = len(las.points)
    out = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    for axis in ("x", "y", "z"):
        out[axis] = np.asarray(las[axis], dtype=np.float64)
    out["intensity"] = np.asarray(las.intensity, dtype=np.float32) / np.float32(65535.0)
    return ScanPoints(out, fmt, "header")
