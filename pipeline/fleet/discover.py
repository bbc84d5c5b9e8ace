"""Expand ``harpnext fleet`` SOURCES into the list of logs to label, and the files skipped on the way.

A source is a file, a folder (searched recursively: see :mod:`pipeline.fleet.kinds` for what is a
log), a glob, ``@list.txt`` (one source per line; relative lines are relative to the list's
folder; ``#`` starts a comment) or an object-store prefix such as ``s3://bucket/drives/``. A file
or folder named as a source is a log whatever its name. Each log keeps its path relative to the
root it was found under, which the output mirrors (:func:`output_rel`).
"""

from __future__ import annotations

import glob
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from harpnext.errors import InputError
from pipeline.fleet.kinds import LOG_SUFFIXES, SHOWN_SKIPPED, Skipped, output_rel
from pipeline.fleet.local_tree import LocalWalk, is_folder_log, local_file, local_folder
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.remote_tree import RemoteWalk
from pipeline.fleet.storage import is_remote

__all__ = ["LOG_SUFFIXES", "Discovery", "LogInput", "Skipped", "discover", "discover_all", "output_rel"]


@dataclass
class Discovery:
    """The logs SOURCES name (largest first), and the files found beside them that are not labelled."""

    logs: list[LogInput]
    skipped: list[Skipped] = field(default_factory=list)  # the first SHOWN_SKIPPED of them
    skipped_count: int = 0


class _Expansion:
    """Logs and skipped files of every source, in the order found."""

    def __init__(self, skip: Path | None) -> None:
        self.skip = skip
        self.logs: list[LogInput] = []
        self.skipped: list[Skipped] = []  # the first SHOWN_SKIPPED
        self.skipped_count = 0

    def add(self, source: str, depth: int = 0) -> None:
        if source.startswith("@"):
            self._listing(source, depth)
        elif is_remote(source):
            self._take(RemoteWalk(source).run())
        elif glob.has_magic(source):
            matches = sorted(glob.glob(source, recursive=True))
            if not matches:
                raise InputError(f"{source}: no file matches")
            for m in matches:
                self.add(m, depth)
        else:
            self._local(Path(source))

    def _take(self, walk: LocalWalk | RemoteWalk) -> None:
        self.logs += walk.logs
        self.skipped += walk.skipped[: SHOWN_SKIPPED - len(self.skipped)]
        self.skipped_count += walk.skipped_count

    def _listing(self, source: str, depth: int) -> None:
        if depth > 4:
            raise InputError(f"{source}: lists nested too deeply")
        listing = Path(source[1:])
        try:
            lines = listing.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise InputError(f"{listing}: cannot read the list: {exc.strerror or exc}") from None
        for line in lines:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            if not is_remote(line) and not line.startswith("@") and not Path(line).is_absolute():
                line = str(listing.parent / line)
            self.add(line, depth + 1)

    def _local(self, path: Path) -> None:
        if not path.exists():
            raise InputError(f"{path}: no such file or folder")
        if path.is_file():
            self.logs.append(local_file(path, path.name))
        elif is_folder_log(path):
            self.logs.append(local_folder(path, path.name))
        else:
            self._take(LocalWalk(path, self.skip).run())


def discover_all(sources: list[str], *, fmt: str, skip: Path | None = None) -> Discovery:
    """Every log named by ``sources``, once each, largest first; refuses two logs with one output.

    ``skip`` (the local output folder) is never searched, so OUT may sit inside a source folder.
    """
    found = _Expansion(skip.resolve() if skip is not None else None)
    for source in sources:
        found.add(str(source))
    seen: dict[str, LogInput] = {}
    for log in found.logs:
        seen.setdefault(log.uri if log.remote else str(Path(log.uri).resolve()), log)
    _refuse_shared_outputs(seen.values(), fmt)
    if not seen:
        raise InputError(
            "no logs found in "
            + ", ".join(map(str, sources))
            + " (looked for *.mcap, *.bag, *.pcap, ROS 2 bag folders, scan files and datasets)"
        )
    logs = sorted(seen.values(), key=lambda log: (-log.size, log.rel))
    return Discovery(logs, found.skipped, found.skipped_count)


def discover(sources: list[str], *, fmt: str, skip: Path | None = None) -> list[LogInput]:
    """The logs of :func:`discover_all` alone."""
    return discover_all(sources, fmt=fmt, skip=skip).logs


def _refuse_shared_outputs(logs: Iterable[LogInput], fmt: str) -> None:
    """An ``InputError`` naming two logs that the naming rule would write to one output.

    Holds every output key while it looks (short strings: a few MB for 10,000 logs).
    """
    by_output: dict[str, str] = {}
    for log in logs:
        out = output_rel(log.rel, fmt)
        other = by_output.setdefault(out, log.uri)
        if other != log.uri:
            raise InputError(
                f"{other} and {log.uri} would both be written to {out}; "
                "label them in separate runs or give their folders as sources"
            )
