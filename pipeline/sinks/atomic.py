"""Atomic output files of the pipeline: ``harpnext.atomic.AtomicFile`` behind the output checks
(an existing output is refused unless overwriting, a folder or a missing parent folder always), or
an object-store upload that is visible only once complete (:func:`open_output`)."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO, Protocol

from harpnext.atomic import AtomicFile as _AtomicFile
from harpnext.errors import InputError
from pipeline.object_store import ObjectWriter, is_url
from pipeline.output_guard import check_overwrite


def check_output(path: str | Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; refuse folders and missing parent folders.

    A URL string (``s3://bucket/key``) is an object-store output: only an existing object is refused.
    """
    if is_url(path):
        check_overwrite(path, overwrite)
        return
    path = Path(path)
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


class OutputFile(Protocol):
    """What a sink writes into: an open binary ``file`` that appears at its target on ``commit``."""

    file: BinaryIO

    def commit(self) -> None: ...

    def abort(self) -> None: ...


def open_output(path: str | Path, overwrite: bool = False) -> OutputFile:
    """The checked output at ``path``: an :class:`AtomicFile`, or for a URL string an object-store
    multipart upload (``pipeline.object_store.ObjectWriter``); either is invisible until committed."""
    if is_url(path):
        check_output(path, overwrite)
        return ObjectWriter(str(path))
    return AtomicFile(path, overwrite)
