"""Atomic output files of the pipeline: ``harpnext.atomic.AtomicFile`` behind the output checks
(an existing output is refused unless overwriting, a folder or a missing parent folder always)."""

from __future__ import annotations

from pathlib import Path

from harpnext.atomic import AtomicFile as _AtomicFile
from harpnext.errors import InputError
from pipeline.output_guard import check_overwrite


def check_output(path: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; refuse folders and missing parent folders."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not an output file")
    check_overwrite(path, overwrite)
    if not path.parent.is_dir():
        raise InputError(f"{path.parent}: output folder does not exist")


class AtomicFile(_AtomicFile):
    """A checked output file that appears at ``path`` only after :meth:`commit`."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        check_output(Path(path), overwrite)
        super().__init__(path)
