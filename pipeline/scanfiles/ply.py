"""PLY files (ascii or binary) through ``plyfile``: the ``vertex`` element's properties are the fields
(matched without regard to case; ``--fields`` renames them, ``base.header_fields``)."""

from __future__ import annotations

from pathlib import Path

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints, header_fields


def read_ply(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"]
    except KeyError:
        raise InputError(f"{path}: the PLY file has no 'vertex' element") from None
    except Exception as exc:  # noqa: BLE001 - plyfile raises PlyParseError/ValueError/struct errors
        raise InputError(f"{path}: not a readable PLY file ({exc.__class__.__name__}: {exc})") from None
    data = vertex.data
    if any(data.dtype[n].kind == "O" for n in data.dtype.names):  # list properties
        data = data[[n for n in data.dtype.names if data.dtype[n].kind != "O"]]
    points, named = header_fields(data, fields, str(path))
    return ScanPoints(points, fmt, named)
