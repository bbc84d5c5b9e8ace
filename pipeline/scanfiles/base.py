"""What every scan-file reader shares: the points it returns, the format names by suffix, the
``--fields`` parser and the column-to-record conversion of headerless formats.

A reader returns the file's points as a structured numpy array with at least ``x``, ``y``, ``z``
(float32) and, where the file has one, an intensity field already in a known scale when the format
fixes one (LAS: 16-bit, divided by 65535 to 0..1); otherwise the raw values go to the labeller's
automatic rule or to ``--intensity-scale``.

A file with a header (PCD, PLY, LAS, a structured ``.npy``) has its field names matched without
regard to case (PDAL writes ``X Y Z Intensity``): ``header_fields`` lower-cases them, and applies
``--fields``, which for such a file renames fields (``intensity=scalar_Intensity``) or, as a list,
names the file's fields in order.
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
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # subtracted from the file's x, y, z (LAS maps)
    notes: tuple[str, ...] = ()  # what the reader did that the user should hear (recentred, 8-bit ...)


def format_of(path: Path) -> str | None:
    """The reader name for ``path`` by its (double) suffix, or None if it is no scan file."""
    name = path.name.lower()
    for suffix, fmt in SCAN_SUFFIXES.items():
        if name.endswith(suffix):
            return fmt
    return None


def parse_fields(spec: str | None) -> tuple[str, ...] | None:
    """``"x,y,z,intensity,_"`` -> a field tuple; ``_`` skips a column. Needs x, y and z.

    ``"intensity=scalar_Intensity,x=X"``: renames (``NAME=FIELD``) for files with a header, kept as
    ``"NAME=FIELD"`` entries; they need not name x, y and z (the header's own are used).
    """
    if spec is None:
        return None
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    if any("=" in n for n in names):
        return _parse_renames(spec, names)
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise InputError(f"--fields {spec!r} lacks {', '.join(missing)} (example: x,y,z,intensity)")
    real = [n for n in names if n != "_"]
    if len(set(real)) != len(real):
        raise InputError(f"--fields {spec!r} names a field twice")
    return names


def _parse_renames(spec: str, entries: tuple[str, ...]) -> tuple[str, ...]:
    """``NAME=FIELD`` entries, stripped; ``InputError`` on a mixed list, an empty side or a name twice."""
    pairs = [tuple(p.strip() for p in e.split("=", 1)) for e in entries if "=" in e]
    if len(pairs) != len(entries):
        raise InputError(
            f"--fields {spec!r} mixes NAME=FIELD renames with a column list; use one or the other"
        )
    if not all(a and b for a, b in pairs):
        raise InputError(
            f"--fields {spec!r}: every rename is NAME=FIELD (example: intensity=scalar_Intensity)"
        )
    if len({a for a, _ in pairs}) != len(pairs):
        raise InputError(f"--fields {spec!r} names a field twice")
    return tuple(f"{a}={b}" for a, b in pairs)


def renames(fields: tuple[str, ...] | None) -> dict[str, str] | None:
    """``{NAME: FIELD}`` of a ``parse_fields`` result of renames, or None for a column list."""
    if not fields or "=" not in fields[0]:
        return None
    return dict(tuple(f.split("=", 1)) for f in fields)  # type: ignore[misc]  # pairs by construction


def refuse_renames(fields: tuple[str, ...] | None, where: str) -> None:
    """A headerless file has no names to rename: ``InputError`` pointing at the column list."""
    if renames(fields) is not None:
        raise InputError(
            f"{where}: the file has no header, so there are no field names to rename; "
            "list its columns in order with --fields (example: x,y,z,intensity,_)"
        )


def header_fields(points: np.ndarray, fields: tuple[str, ...] | None, where: str) -> tuple[np.ndarray, str]:
    """A header format's points under the labeller's names, and where those came from.

    Names are lower-cased where no two fields would collide (``X`` -> ``x``). ``fields`` renames
    (``NAME=FIELD``, FIELD matched exactly or else without regard to case; a field already named
    NAME gives way), or, as a column list, names the file's fields in order (``_`` drops one).
    The result is a view of ``points`` with a dtype of the new names.
    """
    original = list(points.dtype.names or ())
    lowered = [n.lower() for n in original]
    names = [low if lowered.count(low) == 1 else n for n, low in zip(original, lowered, strict=True)]
    mapping = renames(fields)
    if mapping is not None:
        new = _renamed(names, mapping, where)
    elif fields:
        if len(fields) != len(names):
            raise InputError(
                f"{where}: --fields lists {len(fields)} names, but the file has {len(names)} fields "
                f"({', '.join(original)}); list them all, or rename with NAME=FIELD"
            )
        new = [None if f == "_" else f for f in fields]
    else:
        new = list(names)
    return _view_as(points, new), "header, --fields" if fields else "header"


def _renamed(names: list[str], mapping: dict[str, str], where: str) -> list[str | None]:
    """``names`` with each ``{NAME: FIELD}`` applied; None where a field gave way to a rename."""
    if len({s.lower() for s in mapping.values()}) != len(mapping):
        raise InputError(f"{where}: --fields takes one field of the file twice")
    new: list[str | None] = list(names)
    for target, source in mapping.items():
        i = _field_index(names, source, where)
        new = [None if n == target else n for n in new]  # the field it replaces is dropped
        new[i] = target
    return new


def _view_as(points: np.ndarray, new: list[str | None]) -> np.ndarray:
    """``points`` viewed with field i named ``new[i]`` (dropped where None); same bytes, no copy."""
    dt = points.dtype
    assert dt.fields is not None and dt.names is not None  # a structured array
    kept = [(dt.fields[old], name) for old, name in zip(dt.names, new, strict=True) if name is not None]
    names: list[str] = [name for _, name in kept]
    formats: list[np.dtype] = [f[0] for f, _ in kept]
    offsets: list[int] = [f[1] for f, _ in kept]
    view = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": dt.itemsize})
    return points.view(view)


def _field_index(names: list[str], source: str, where: str) -> int:
    """The index of field ``source`` in ``names``: exact, else the one that matches without case."""
    if source in names:
        return names.index(source)
    matches = [i for i, n in enumerate(names) if n.lower() == source.lower()]
    if len(matches) != 1:
        raise InputError(
            f"{where}: --fields names {source!r}, which is not a field of the file ({', '.join(names)})"
        )
    return matches[0]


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
