"""The one check before any output is written: an existing output is replaced only when asked."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import OutputExistsError


def check_overwrite(path: Path, overwrite: bool) -> None:
    """Raise ``OutputExistsError`` when ``path`` exists and ``overwrite`` (``--overwrite``) is false."""
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass --overwrite to replace it")
