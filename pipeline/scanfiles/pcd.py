"""PCD files (ascii, binary, binary_compressed) through ``pypcd4``; the header names the fields."""

from __future__ import annotations

from pathlib import Path

from harpnext.errors import InputError
from pipeline.scanfiles.base import ScanPoints


def read_pcd(path: Path, *, fmt: str, fields: tuple[str, ...] | None) -> ScanPoints:
    from pypcd4 import PointCloud

    if fields:
        raise InputError(f"{path}: a PCD header names its own fields; drop --fields")
    try:
        cloud = PointCloud.from_path(path)
    except Exception as exc:  # noqa: BLE001 - pypcd4 raises bare ValueError/struct/lzf errors
        raise InputError(f"{path}: not a readable PCD file ({exc.__class__.__name__}: {exc})") from None
    return ScanPoints(cloud.pc_data, fmt, "header")
