"""What every scan-file reader shares: the points it returns, the format names by suffix, the
``--fields`` parser and the column-to-record conversion of headerless formats.

A reader returns the file's points as a structured numpy array with at least ``x``, ``y``, ``z``
(float32) and, where the file has one, an intensity field already in a known scale when the format
fixes one (LAS: 16-bit, divided by 65535 to 0..1); otherwise the raw values go to the labeller's
automatic 0..1 / 0..255 rule or to ``--intensity-scale``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harpnext.errors import InputError

# longest suffix first: ".pcd.bin" before ".bin"
SCAN_SUFFIXES: dict[str, str] = {
    ".pcd.bin": "nuscenes-bin",
    ".bin": "kitti-bin",
    ".pcd": "pcd",
    ".ply": "ply",
    ".las": "las",
    ".laz": "las",
    ".npy": "npy",
    ".npz": "npz",
}


@dataclass
class ScanPoints:
    """One scan read from a file: structured points, the reader's name and where the fields came from."""

    points: np.ndarray  # (N,) structured, fields x, y, z (+ intensity, ring, time ...)
    format: str
    fields_from: str  # "header" (the file names them), "--fields", or "default layout"
    frame_id: str = "lidar"
    stamp_ns: int = 0


def format_of(path: Path) -> str | None:
    """The reader name for ``path`` by its (double) suffix, or None if it is no scan file."""
    name = path.name.lower()
    for suffix, fmt in SCAN_SUFFIXES.items():
        if name.endswith(suffix):
            return fmt
    return None


def parse_fields(spec: str | None) -> tuple[str, ...] | None:
    """``"x,y,z,intensity,_"`` -> a field tuple; ``_`` skips a column. Needs x, y and z."""
    if spec is None:
        return None
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise InputError(f"--fields {spec!r} lacks {', '.join(missing)} (example: x,y,z,intensity)")
    real = [n for n in names if n != "_"]
    if len(set(real)) != len(real):
        raise InputError(f"--fields {spec!r} names a field twice")
    return names


def columns_to_records(data: np.ndarray, names: tuple[str, ...], where: str) -> np.ndarray:
    """An (N, K) numeric array as a structured array with the given column names (``_`` dropped)."""
    if data.ndim != 2 or data.shape[1] != len(names):
        raise InputError(
            f"{where}: {data.shape[1] if data.ndim == 2 else '?'} values per point, but the field list "
            f"{','.join(names)} has {len(names)}; pass --fields to say what the columns are"
        )
    kept = [(i, n) for i, n in enumerate(names) if n != "_"]
    out = np.empty(data.shape[0], dtype=[(n, "<f4") for _, n in kept])
    for i, n in kept:
        out[n] = data[:, i]
    return out
