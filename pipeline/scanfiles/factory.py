"""``read_scan_file``: the reader for a scan file, picked by its name (``base.format_of``).

The readers are imported when a file of their format is met: PLY, PCD and LAS need optional
libraries (the ``scans`` extra), and a missing one is named in the error.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from harpnext.errors import InputError
from pipeline.scanfiles.base import SCAN_SUFFIXES, ScanPoints, format_of

#: a reader: ``reader(path, fmt=..., fields=...)``
Reader = Callable[..., ScanPoints]

#: format -> (module in ``pipeline.scanfiles``, reader function)
READERS: dict[str, tuple[str, str]] = {
    "kitti-bin": ("raw_bin", "read_raw_bin"),
    "nuscenes-bin": ("raw_bin", "read_raw_bin"),
    "pcd": ("pcd", "read_pcd"),
    "ply": ("ply", "read_ply"),
    "las": ("las", "read_las"),
    "npy": ("numpy_file", "read_numpy"),
    "npz": ("numpy_file", "read_numpy"),
}


def reader_for(path: Path, fmt: str) -> Reader:
    """The reader function of ``fmt``; ``InputError`` naming the package its module needs if missing."""
    module, name = READERS[fmt]
    try:
        found: Reader = getattr(importlib.import_module(f"pipeline.scanfiles.{module}"), name)
    except ImportError as exc:
        raise InputError(
            f"{path}: reading {fmt} files needs the '{exc.name}' package; pip install 'harpnext[scans]'"
        ) from None
    return found


def read_scan_file(path: Path, *, fields: tuple[str, ...] | None = None) -> ScanPoints:
    """Read one scan file with the reader for its format; ``InputError`` on a file it cannot use."""
    fmt = format_of(path)
    if fmt is None:
        raise InputError(f"{path}: not a scan file ({', '.join(SCAN_SUFFIXES)})")
    scan = reader_for(path, fmt)(path, fmt=fmt, fields=fields)
    for axis in ("x", "y", "z"):
        if scan.points.dtype.names is None or axis not in scan.points.dtype.names:
            names = ", ".join(scan.points.dtype.names or ())
            raise InputError(
                f"{path}: the points have no {axis} field (fields: {names}); "
                f"name the field with --fields {axis}=FIELD"
            )
    return scan
