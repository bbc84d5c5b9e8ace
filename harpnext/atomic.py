"""Atomic file writes: write beside the target, fsync, rename, so a target is whole or absent."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temp_path_for(target: Path) -> Path:
    """A unique hidden temporary path in the target's folder (same file system, so rename is atomic)."""
    return target.with_name(f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def stale_temps(target: Path) -> list[Path]:
    """Temporary files a crashed writer of ``target`` left behind."""
    return sorted(target.parent.glob(f".{target.name}.tmp-*"))


def fsync_path(path: Path) -> None:
    """Flush a file (or folder entry table) to disk."""
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) if path.is_dir() else os.O_RDONLY
    try:
        fd = os.open(path, flags)
    except OSError:  # some platforms cannot open folders
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
    with atomic_target(target) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
