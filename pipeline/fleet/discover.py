"""Expand ``harpnext fleet`` SOURCES into the list of logs to label.

A source is a file, a folder (searched recursively for ``*.mcap`` files, ROS 1 ``*.bag`` files and
ROS 2 bag folders, i.e. folders holding ``metadata.yaml``), a glob, ``@list.txt`` (one source per
line; relative lines are relative to the list's folder; ``#`` starts a comment) or an object-store
prefix such as ``s3://bucket/drives/``. Each log keeps its path relative to the root it was found
under, which the output mirrors.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from harpnext.errors import InputError
from pipeline.fleet.layout import PREFIX
from pipeline.fleet.storage import is_remote, remote_identity, walk_remote

LOG_SUFFIXES = (".mcap", ".bag")


@dataclass(frozen=True)
class LogInput:
    """One log of the fleet: where it is, what it is called under its root, and its identity."""

    uri: str  # local path or URL; a ROS 2 bag is its folder
    rel: str  # '/'-separated path relative to the source root
    size: int  # bytes (all files of a ROS 2 bag folder)
    identity: str  # mtime (local) or ETag (object store): a changed log is relabelled
    files: tuple[str, ...] = field(default=())  # remote ROS 2 bag: the folder's object URLs

    @property
    def remote(self) -> bool:
        return is_remote(self.uri)


def output_rel(rel: str, fmt: str) -> str:
    """The output key of a log: its relative path with the format's suffix (a bag folder gains one)."""
    p = PurePosixPath(rel)
    stem = p.with_suffix("") if p.suffix in LOG_SUFFIXES else p
    return f"{stem}.{fmt}"


def _local_file(path: Path, rel: str) -> LogInput:
    st = path.stat()
    return LogInput(str(path), rel, st.st_size, f"mtime_ns={st.st_mtime_ns}")


def _local_bag_folder(path: Path, rel: str) -> LogInput:
    stats = [p.stat() for p in path.rglob("*") if p.is_file()]
    size = sum(s.st_size for s in stats)
    mtime = max((s.st_mtime_ns for s in stats), default=0)
    return LogInput(str(path), rel, size, f"mtime_ns={mtime}")


def _is_bag_folder(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _walk_local(root: Path, skip: Path | None) -> list[LogInput]:
    found = []
    for dirpath, dirs, files in os.walk(root):
        here = Path(dirpath)
        keep = []
        for d in sorted(dirs):
            sub = here / d
            if d.startswith(".") or d == PREFIX or (skip is not None and sub.resolve() == skip):
                continue
            if _is_bag_folder(sub):
                found.append(_local_bag_folder(sub, sub.relative_to(root).as_posix()))
            else:
                keep.append(d)
        dirs[:] = keep
        for name in sorted(files):
            if name.endswith(LOG_SUFFIXES) and not name.startswith("."):
                p = here / name
                found.append(_local_file(p, p.relative_to(root).as_posix()))
    return found


def _expand_remote(uri: str) -> list[LogInput]:
    objects = list(walk_remote(uri))
    if len(objects) == 1 and objects[0][0] == uri:  # one object named exactly
        url, info = objects[0]
        return [LogInput(url, url.rsplit("/", 1)[-1], int(info.get("size") or 0), remote_identity(info))]
    root = uri.rstrip("/")
    rels = {url: url[len(root) + 1 :] for url, _ in objects}
    bag_dirs = sorted(
        {str(PurePosixPath(r).parent) for r in rels.values() if PurePosixPath(r).name == "metadata.yaml"}
    )
    found: list[LogInput] = []
    in_bag: set[str] = set()
    for d in bag_dirs:
        members = [(url, info) for url, info in objects if rels[url].startswith("" if d == "." else d + "/")]
        in_bag.update(url for url, _ in members)
        rel = d if d != "." else root.rsplit("/", 1)[-1]
        ident = ",".join(remote_identity(info) for _, info in members)
        found.append(
            LogInput(
                f"{root}/{d}" if d != "." else root,
                rel,
                sum(int(i.get("size") or 0) for _, i in members),
                ident,
                tuple(url for url, _ in members),
            )
        )
    for url, info in objects:
        name = PurePosixPath(rels[url]).name
        if url in in_bag or not name.endswith(LOG_SUFFIXES) or name.startswith("."):
            continue
        if any(part == PREFIX for part in PurePosixPath(rels[url]).parts):
            continue
        found.append(LogInput(url, rels[url], int(info.get("size") or 0), remote_identity(info)))
    return found


def _expand(source: str, skip: Path | None, depth: int = 0) -> list[LogInput]:
    if source.startswith("@"):
        if depth > 4:
            raise InputError(f"{source}: lists nested too deeply")
        listing = Path(source[1:])
        try:
            lines = listing.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise InputError(f"{listing}: cannot read the list: {exc.strerror or exc}") from None
        out = []
        for line in lines:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            if not is_remote(line) and not line.startswith("@") and not Path(line).is_absolute():
                line = str(listing.parent / line)
            out += _expand(line, skip, depth + 1)
        return out
    if is_remote(source):
        return _expand_remote(source)
    if glob.has_magic(source):
        matches = sorted(glob.glob(source, recursive=True))
        if not matches:
            raise InputError(f"{source}: no file matches")
        return [x for m in matches for x in _expand(m, skip, depth)]
    path = Path(source)
    if not path.exists():
        raise InputError(f"{source}: no such file or folder")
    if path.is_file() or _is_bag_folder(path):
        return [_local_file(path, path.name) if path.is_file() else _local_bag_folder(path, path.name)]
    return _walk_local(path, skip)


def discover(sources: list[str], *, fmt: str, skip: Path | None = None) -> list[LogInput]:
    """Every log named by ``sources``, once each, largest first; refuses two logs with one output.

    ``skip`` (the local output folder) is never searched, so OUT may sit inside a source folder.
    """
    skip = skip.resolve() if skip is not None else None
    seen: dict[str, LogInput] = {}
    for source in sources:
        for log in _expand(str(source), skip):
            key = log.uri if log.remote else str(Path(log.uri).resolve())
            seen.setdefault(key, log)
    by_output: dict[str, LogInput] = {}
    for log in seen.values():
        out = output_rel(log.rel, fmt)
        other = by_output.get(out)
        if other is not None:
            raise InputError(
                f"{other.uri} and {log.uri} would both be written to {out}; "
                "label them in separate runs or give their folders as sources"
            )
        by_output[out] = log
    if not seen:
        raise InputError(
            "no logs found in "
            + ", ".join(map(str, sources))
            + " (looked for *.mcap, *.bag, ROS 2 bag folders)"
        )
    return sorted(seen.values(), key=lambda log: (-log.size, log.rel))
