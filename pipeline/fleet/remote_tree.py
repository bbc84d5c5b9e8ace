"""The logs under an object-store prefix, by the same rules as a local folder (:mod:`pipeline.fleet.kinds`).

An object store has no folders, only keys: a ROS 2 bag or dataset "folder" is the prefix of its
marker (``metadata.yaml``, ``manifest.json``) and holds every object under it; a scan-file folder
is the outermost prefix holding scan files directly and holds every scan file under it. A pcap's
metadata JSON beside it is fetched with it. Other objects are skipped, with their reason.
"""

from __future__ import annotations

from pathlib import PurePosixPath
from typing import Any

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
from pipeline.fleet.storage import remote_identity, walk_remote

Entry = tuple[str, int, str]  # an object of the listing: (URL, size, identity)
REMOTE_PARQUET = "a Parquet object: name it as a source to label it (scan-schema Parquet)"


def _size(info: dict[str, Any]) -> int:
    return int(info.get("size") or 0)


def _parent(rel: str) -> str:
    return str(PurePosixPath(rel).parent)


def _folder_of(rel: str, folders: set[str]) -> str | None:
    """The folder of ``folders`` (none inside another) holding ``rel``, if any: by its parents, no scan."""
    for parent in PurePosixPath(rel).parents:
        if str(parent) in folders:
            return str(parent)
    return None


def _outermost(folders: set[str]) -> list[str]:
    """The folders not inside another of them, sorted (each checked by its parents: a listing may hold
    thousands of bag folders)."""
    return sorted(f for f in folders if _folder_of(f, folders) is None)


class RemoteWalk:
    """One listing of a remote prefix: the logs found and the objects skipped.

    Each object is kept as its URL, size and identity only (not the store's whole listing entry).
    """

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.logs: list[LogInput] = []
        self.skipped: list[Skipped] = []  # the first SHOWN_SKIPPED (the rest counted)
        self.skipped_count = 0

    def run(self) -> RemoteWalk:
        objects = [(url, _size(info), remote_identity(info)) for url, info in walk_remote(self.uri)]
        if len(objects) == 1 and objects[0][0] == self.uri:  # one object named exactly
            url, size, identity = objects[0]
            self.logs.append(LogInput(url, url.rsplit("/", 1)[-1], size, identity))
            return self
        self.root = self.uri.rstrip("/")
        entries = {obj[0][len(self.root) + 1 :]: obj for obj in objects}
        del objects
        entries = {r: e for r, e in entries.items() if PREFIX not in PurePosixPath(r).parts}
        taken = self._folder_logs(entries)
        self._file_logs({r: e for r, e in entries.items() if r not in taken})
        return self

    def _folder_logs(self, entries: dict[str, Entry]) -> set[str]:
        """Bag, dataset and scan-file folders as logs; returns the keys they hold."""
        marked = _outermost(
            {_parent(r) for r in entries if PurePosixPath(r).name in (BAG_MARKER, DATASET_MARKER)}
        )
        taken = self._group(marked, entries, list(entries))
        left = [r for r in entries if r not in taken and is_scan_file(PurePosixPath(r).name)]
        return taken | self._group(_outermost({_parent(r) for r in left}), entries, left)

    def _group(self, folders: list[str], entries: dict[str, Entry], rels: list[str]) -> set[str]:
        """Each of ``folders`` as a log of the ``rels`` under it (one pass); returns the keys taken."""
        members: dict[str, list[str]] = {f: [] for f in folders}
        holders = set(folders)
        for rel in rels:
            folder = _folder_of(rel, holders)
            if folder is not None:
                members[folder].append(rel)
        for folder in folders:
            self._add_folder(folder, members[folder], entries)
        return {r for held in members.values() for r in held}

    def _add_folder(self, folder: str, members: list[str], entries: dict[str, Entry]) -> None:
        rel = folder if folder != "." else self.root.rsplit("/", 1)[-1]
        objs = [entries[r] for r in sorted(members)]
        self.logs.append(
            LogInput(
                f"{self.root}/{folder}" if folder != "." else self.root,
                rel,
                sum(o[1] for o in objs),
                ",".join(o[2] for o in objs),
                tuple(o[0] for o in objs),
            )
        )

    def _file_logs(self, entries: dict[str, Entry]) -> None:
        """The log files among ``entries`` (a pcap with its sidecar); the rest skipped."""
        by_folder: dict[str, set[str]] = {}
        for rel in entries:
            by_folder.setdefault(_parent(rel), set()).add(PurePosixPath(rel).name)
        for rel, (url, size, identity) in sorted(entries.items()):
            name = PurePosixPath(rel).name
            siblings = by_folder[_parent(rel)]
            if is_log_file(name):
                json_rel = rel[: -len(".pcap")] + ".json" if name.endswith(".pcap") else ""
                side = (entries[json_rel][0],) if json_rel in entries else ()
                self.logs.append(LogInput(url, rel, size, identity, sidecars=side))
            elif name.startswith(".") or is_pcap_sidecar(name, siblings):
                continue
            else:
                self.skipped_count += 1
                if len(self.skipped) < SHOWN_SKIPPED:
                    reason = REMOTE_PARQUET if name.endswith(".parquet") else skip_reason(name)
                    self.skipped.append(Skipped(url, reason))
