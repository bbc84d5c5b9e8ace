"""The one check before any output is written: an existing output is replaced only when asked."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import OutputExistsError
from pipeline.object_store import exists, is_url


def check_overwrite(path: str | Path, overwrite: bool) -> None:
    """Raise ``OutputExistsError`` when ``path`` exists and ``overwrite`` (``--overwrite``) is false.

    ``path`` may be an object-store URL string (``s3://bucket/key``): the store is asked.
    """
    if overwrite:
        return
    if exists(str(path)) if is_url(path) else Path(path).exists():
        raise OutputExistsError(f"{path} exists; pass --overwrite to replace it")
