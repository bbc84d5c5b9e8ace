"""Atomic output files: write a temporary file beside the target, fsync, rename into place."""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

from harpnext.atomic import fsync_path, temp_path_for
from harpnext.errors import InputError
from pipeline.errors import OutputExistsError


def check_output(path: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; refuse folders and missing parent folders."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not an output file")
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise InputError(f"{path.parent}: output folder does not exist")


class AtomicFile:
    """A binary file that appears at ``path`` only after :meth:`commit`; :meth:`abort` leaves nothing."""

    def __init__(self, path: str | Path, overwrite: bool = False):
        self.path = Path(path)
        check_output(self.path, overwrite)
        self.tmp = temp_path_for(self.path)
        self.file: BinaryIO = open(self.tmp, "wb")
        self.done = False

    def commit(self) -> None:
        """Flush, fsync and rename into place (also fsyncs the folder so the rename is durable)."""
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()
        os.replace(self.tmp, self.path)
        self.done = True
        fsync_path(self.path.parent)

    def abort(self) -> None:
        """Close and delete the temporary file; the target is left as it was."""
        if self.done:
            return
        self.done = True
        try:
            self.file.close()
        finally:
            try:
                self.tmp.unlink()
            except FileNotFoundError:
                pass
