"""The logs under a local folder (see :mod:`pipeline.fleet.kinds` for what counts as a log).

The walk is top-down: a ROS 2 bag or dataset folder is one log and is not searched further; a
folder holding scan files is one log of every scan file under it (what ``harpnext label FOLDER``
reads), while the mcap, bag and pcap files inside it stay logs of their own. Anything else is
recorded as skipped, with its reason.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from pipeline.fleet.kinds import (
    BAG_MARKER,
    DATASET_MARKER,
    SHOWN_SKIPPED,
    Skipped,
    is_log_file,
    is_pcap_sidecar,
    is_scan_file,
    skip_reason,
)
from pipeline.fleet.layout import PREFIX
from pipeline.fleet.log_input import LogInput


def is_folder_log(path: Path) -> bool:
    """A ROS 2 bag folder or a dataset folder: one log, never searched further."""
    return path.is_dir() and ((path / BAG_MARKER).is_file() or (path / DATASET_MARKER).is_file())


def local_file(path: Path, rel: str) -> LogInput:
    """One log file; its identity is its mtime."""
    st = path.stat()
    return LogInput(str(path), rel, st.st_size, f"mtime_ns={st.st_mtime_ns}")


def local_folder(path: Path, rel: str, files: Iterable[Path] | None = None) -> LogInput:
    """A folder log (every file under it, or ``files``): its size is theirs, its identity the newest mtime."""
    stats = [p.stat() for p in (files if files is not None else path.rglob("*")) if p.is_file()]
    size = sum(s.st_size for s in stats)
    mtime = max((s.st_mtime_ns for s in stats), default=0)
    return LogInput(str(path), rel, size, f"mtime_ns={mtime}")


def _is_scan_parquet(path: Path) -> bool:
    from pipeline.sources.dataset_source import is_scan_parquet  # pyarrow, only for a .parquet found

    return is_scan_parquet(path)


class LocalWalk:
    """One walk of a local source folder: the logs found and the files skipped."""

    def __init__(self, root: Path, skip: Path | None) -> None:
        self.root, self.skip = root, skip
        self.logs: list[LogInput] = []
        self.skipped: list[Skipped] = []  # the first SHOWN_SKIPPED (the rest counted)
        self.skipped_count = 0
        self.scan_roots: set[Path] = set()

    def rel(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix() if path != self.root else self.root.name

    def run(self) -> LocalWalk:
        for dirpath, dirs, files in os.walk(self.root):
            here = Path(dirpath)
            dirs[:] = self._folders(here, sorted(dirs))
            self._files(here, sorted(files))
        return self

    def _folders(self, here: Path, dirs: list[str]) -> list[str]:
        """The subfolders to search; bag and dataset folders become logs instead."""
        keep = []
        for d in dirs:
            sub = here / d
            if d.startswith(".") or d == PREFIX or (self.skip is not None and sub.resolve() == self.skip):
                continue
            if is_folder_log(sub):
                self.logs.append(local_folder(sub, self.rel(sub)))
            else:
                keep.append(d)
        return keep

    def _in_scan_log(self, here: Path) -> bool:
        return here in self.scan_roots or any(p in self.scan_roots for p in here.parents)

    def _files(self, here: Path, files: list[str]) -> None:
        names = set(files)
        in_scans = self._in_scan_log(here)
        if not in_scans and any(is_scan_file(n) for n in files):
            self.scan_roots.add(here)
            scans = [p for p in here.rglob("*") if is_scan_file(p.name) and p.is_file()]
            self.logs.append(local_folder(here, self.rel(here), scans))
            in_scans = True
        for name in files:
            path = here / name
            if is_log_file(name) or (name.endswith(".parquet") and _is_scan_parquet(path)):
                self.logs.append(local_file(path, path.relative_to(self.root).as_posix()))
            elif name.startswith(".") or is_pcap_sidecar(name, names) or (in_scans and is_scan_file(name)):
                continue
            else:
                self.skipped_count += 1
                if len(self.skipped) < SHOWN_SKIPPED:
                    self.skipped.append(Skipped(str(path), skip_reason(name)))
