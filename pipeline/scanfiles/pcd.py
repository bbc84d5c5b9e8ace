"""PCD files (ascii, binary, binary_compressed) through ``pypcd4``; the header names the fields
(matched without regard to case; ``--fields`` renames them, ``base.header_fields``)."""

from __future__ import annotations

from pathlib import Path

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints, header_fields


def read_pcd(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    from pypcd4 import PointCloud

    try:
        cloud = PointCloud.from_path(path)
    except Exception as exc:  # noqa: BLE001 - pypcd4 raises bare ValueError/struct/lzf errors
        raise InputError(f"{path}: not a readable PCD file ({exc.__class__.__name__}: {exc})") from None
    points, named = header_fields(cloud.pc_data, fields, str(path))
    return ScanPoints(points, fmt, named)
