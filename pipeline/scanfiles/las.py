"""LAS / LAZ files through ``laspy`` (LAZ decompressed by ``lazrs``).

Coordinates are the scaled x, y, z of the file (float64 there, float32 here). A file in map
coordinates (UTM, state plane: an axis whose centre lies over ``MAP_CENTRE_M`` from 0) is recentred:
that axis's centre, rounded to the metre, is subtracted in float64 before the cast, since float32
would round a point 4,000 km out to 0.25 m. The offset is said in the scan's notes (add it back for
map positions); such a cloud is not around a sensor, which the network expects.

LAS intensity is 16-bit by the specification and divided by 65535 to 0..1, unless every value of
the file is within 0..255 (an 8-bit intensity stored in the 16-bit field, as many converters
write it): then it is divided by 255, and the notes say so. ``--fields NAME=DIMENSION`` takes a
field from another dimension (``intensity=user_data``, an extra-bytes ``reflectance``), matched
without regard to case, in the dimension's own type.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints, renames

#: an axis whose centre lies further than this from 0 is in map coordinates, and is recentred
MAP_CENTRE_M = 1000.0


def read_las(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    """The file's points: x, y, z (recentred if in map coordinates), intensity 0..1, mapped fields."""
    import laspy

    mapping = renames(fields)
    if fields and mapping is None:
        raise InputError(
            f"{path}: LAS names its own dimensions; --fields takes NAME=DIMENSION renames "
            "(example: intensity=user_data)"
        )
    try:
        las = laspy.read(path)
    except Exception as exc:  # noqa: BLE001 - laspy raises LaspyException, ValueError, lazrs errors
        raise InputError(f"{path}: not a readable LAS/LAZ file ({exc.__class__.__name__}: {exc})") from None
    sources = {"x": "x", "y": "y", "z": "z", "intensity": "intensity", **(mapping or {})}
    columns = {name: _dimension(las, dim, path) for name, dim in sources.items()}
    notes: list[str] = []
    origin = _recentre(columns, path, notes)
    if sources["intensity"] == "intensity":
        columns["intensity"] = _las_intensity(columns["intensity"], path, notes)
    out = np.empty(len(las.points), dtype=[(n, _out_type(n, c)) for n, c in columns.items()])
    for name, col in columns.items():
        out[name] = col
    return ScanPoints(out, fmt, "header, --fields" if fields else "header", origin=origin, notes=tuple(notes))


def _dimension(las: Any, name: str, path: Path) -> np.ndarray:
    """A dimension's values: x, y, z scaled (float64), any other by its name, matched without case."""
    if name.lower() in ("x", "y", "z"):
        return np.asarray(las[name.lower()], dtype=np.float64)
    dims = list(las.point_format.dimension_names)
    found = [d for d in dims if d == name] or [d for d in dims if d.lower() == name.lower()]
    if len(found) != 1:
        raise InputError(f"{path}: --fields names {name!r}, which is not a dimension ({', '.join(dims)})")
    return np.asarray(las[found[0]])


def _out_type(name: str, col: np.ndarray) -> np.dtype:
    """float32 for the coordinates and a float intensity, else the dimension's own type."""
    return np.dtype("<f4") if name in ("x", "y", "z") or col.dtype.kind == "f" else col.dtype


def _recentre(columns: dict[str, np.ndarray], path: Path, notes: list[str]) -> tuple[float, float, float]:
    """Subtract (in float64, in place in ``columns``) the rounded centre of every axis beyond
    ``MAP_CENTRE_M``; the offset subtracted, with a note when it is not zero."""
    offset = []
    for axis in ("x", "y", "z"):
        col = columns[axis]
        centre = (float(col.min()) + float(col.max())) / 2 if col.size else 0.0
        shift = float(round(centre)) if abs(centre) > MAP_CENTRE_M else 0.0
        if shift:
            columns[axis] = col - shift
        offset.append(shift)
    ox, oy, oz = offset
    if any(offset):
        notes.append(
            f"{path.name}: map coordinates, recentred: ({ox:.0f}, {oy:.0f}, {oz:.0f}) m subtracted "
            "before float32 (add it back for map positions); the cloud is not around a sensor, "
            "as the network expects, so its labels may be poor"
        )
    return ox, oy, oz


def _las_intensity(raw: np.ndarray, path: Path, notes: list[str]) -> np.ndarray:
    """LAS intensity to 0..1: by 65535 (16-bit), or by 255 when every value is within 0..255."""
    if raw.size and 0 < int(raw.max()) <= 255:
        notes.append(f"{path.name}: LAS intensity within 0..255 in its 16-bit field: read as 8-bit (/255)")
        return raw.astype(np.float32) / np.float32(255.0)
    return raw.astype(np.float32) / np.float32(65535.0)
