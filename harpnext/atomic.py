"""Atomic file writes: write beside the target, fsync, rename, fsync the folder, so a target is whole
or absent.

One mechanism for every output of the project: :class:`AtomicFile` (an open binary file with
``commit`` / ``abort``, for writers that stay open across calls, e.g. the label job's sinks),
:func:`atomic_write` (the same as a ``with`` block), :func:`atomic_target` (a temporary *path*, for
libraries that open the file themselves) and :func:`write_text_atomic`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


def temp_path_for(target: Path) -> Path:
    """A unique hidden temporary path in the target's folder (same file system, so rename is atomic)."""
    return target.with_name(f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def stale_temps(target: Path) -> list[Path]:
    """Temporary files a crashed writer of ``target`` left behind."""
    return sorted(target.parent.glob(f".{target.name}.tmp-*"))


def remove_own_temps(target: Path) -> None:
    """Delete the temporary files and folders of ``target`` that this process made.

    The last resort of a writer that was interrupted (Ctrl-C) between making its temporary output
    and handing it to the object that would abort it: other processes' temporaries stay.
    """
    own = f".{target.name}.tmp-{os.getpid()}-"
    for tmp in (t for t in stale_temps(target) if t.name.startswith(own)):
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)


def fsync_path(path: Path) -> None:
    """Flush a file (or folder entry table) to disk; a no-op where the platform cannot."""
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) if path.is_dir() else os.O_RDONLY
    try:
        fd = os.open(path, flags)
    except OSError:  # some platforms cannot open folders
        return
    try:
        with contextlib.suppress(OSError):  # some file systems refuse fsync on folders
            os.fsync(fd)
    finally:
        os.close(fd)


class AtomicFile:
    """A binary file that appears at ``path`` only after :meth:`commit`; :meth:`abort` leaves nothing.

    The parent folder must exist. ``file`` is the open temporary file to write to.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tmp = temp_path_for(self.path)
        self.done = False
        try:  # a Ctrl-C right after the file is made, before it is ours to abort, must not leave it
            self.file: BinaryIO = open(self.tmp, "wb")  # noqa: SIM115 - closed by commit() or abort()
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise

    def commit(self) -> None:
        """Flush, fsync and rename into place, then fsync the folder so the rename is durable."""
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
            self.tmp.unlink(missing_ok=True)


@contextmanager
def atomic_write(target: Path | str) -> Iterator[BinaryIO]:
    """Yield an open binary file that replaces ``target`` when the block ends without error."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    out = AtomicFile(target)
    try:
        yield out.file
        out.commit()
    except BaseException:
        out.abort()
        raise


@contextmanager
def atomic_target(target: Path | str) -> Iterator[Path]:
    """Yield a temporary path; on success fsync it and rename it onto ``target``, else delete it."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(target)
    try:
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, target)
        fsync_path(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(target: Path | str, text: str) -> None:
    """Write a text file atomically."""
    with atomic_write(target) as f:
        f.write(text.encode("utf-8"))
