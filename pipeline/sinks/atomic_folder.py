"""Atomic output folders: built in a hidden temporary folder beside the target, renamed into place."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from harpnext.atomic import fsync_path, temp_path_for
from harpnext.errors import InputError
from pipeline.output_guard import check_overwrite


def check_output_folder(path: Path, overwrite: bool) -> None:
    """Refuse an existing output (file or folder) unless ``overwrite``, and a missing parent folder."""
    check_overwrite(path, overwrite)
    if path.is_file():
        raise InputError(f"{path}: is a file; this output format writes a folder")
    if not path.parent.is_dir():
        raise InputError(f"{path.parent}: output folder does not exist")


class AtomicFolder:
    """A folder that appears at ``path`` only after :meth:`commit`; :meth:`abort` leaves nothing."""

    def __init__(self, path: str | Path, overwrite: bool = False):
        self.path = Path(path)
        check_output_folder(self.path, overwrite)
        self.tmp = temp_path_for(self.path)
        self.tmp.mkdir()
        self.done = False

    def commit(self) -> None:
        """Move the finished folder into place (an existing one, with overwrite, is replaced)."""
        old = None
        if self.path.exists():
            old = temp_path_for(self.path)
            os.replace(self.path, old)
        try:
            os.replace(self.tmp, self.path)
        except BaseException:
            if old is not None:  # put the previous output back rather than leave it hidden
                os.replace(old, self.path)
            raise
        self.done = True
        fsync_path(self.path.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        if not self.done:
            self.done = True
            shutil.rmtree(self.tmp, ignore_errors=True)
