"""The logs under an object-store prefix, by the same rules as a local folder (:mod:`pipeline.fleet.kinds`).

An object store has no folders, only keys: a ROS 2 bag or dataset "folder" is the prefix of its
marker (``metadata.yaml``, ``manifest.json``) and holds every object under it; a scan-file folder
is the outermost prefix holding scan files directly and holds every scan file under it. A pcap's
metadata JSON beside it is fetched with it. Other objects are skipped, with their reason.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from pathlib import PurePosixPath
from typing import Any

from pipeline.fleet.kinds import (
    BAG_MARKER,
    DATASET_MARKER,
    PCAP_SIDECAR,
    SHOWN_SKIPPED,
    Skipped,
    is_log_file,
    is_scan_file,
    skip_reason,
)
from pipeline.fleet.layout import PREFIX
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.storage import Store, remote_identity, walk_remote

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


def _under(rel: str, folder: str) -> bool:
    return folder == "." or rel.startswith(folder + "/")


def _outermost(folders: set[str]) -> list[str]:
    """The folders not inside another of them, sorted (each checked by its parents: a listing may hold
    thousands of bag folders)."""
    return sorted(f for f in folders if _folder_of(f, folders) is None)


class RemoteWalk:
    """One streamed listing of a remote prefix: the logs found and the objects skipped.

    The listing comes in key order, and each object is decided once every folder above it can no
    longer turn out to be a bag or dataset folder: once the listing has passed where that folder's
    ``metadata.yaml`` would sort (the prefix's own markers are asked for up front). Until then it
    waits as its URL, size and identity only. A bag or dataset folder's objects are one log, sent
    on as the listing leaves the folder; scan files wait for the end (each is a file of a log), and
    so does nothing else: log files go on as they are decided, other objects are counted.
    """

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.root = uri.rstrip("/")
        self.logs: list[LogInput] = []
        self.skipped: list[Skipped] = []  # the first SHOWN_SKIPPED (the rest counted)
        self.skipped_count = 0
        self._marked: set[str] = set()  # bag and dataset folders seen so far
        self._waiting: deque[tuple[str, str, Entry]] = deque()  # (threshold, rel, entry), in key order
        self._bag: tuple[str, list[tuple[str, Entry]]] | None = None  # the bag folder being listed
        self._scans: dict[str, Entry] = {}
        self._jsons: list[tuple[str, str, Entry]] = []  # heap of (its pcap's rel, rel, entry)

    def run(self) -> RemoteWalk:
        objects = walk_remote(self.uri)
        first = next(objects, None)
        if first is not None and first[0] == self.uri:  # one object named exactly
            url, info = first
            self.logs.append(LogInput(url, url.rsplit("/", 1)[-1], _size(info), remote_identity(info)))
            return self
        store = Store(self.root)
        self._marked = {"." for m in (BAG_MARKER, DATASET_MARKER) if first is not None and store.exists(m)}
        for url, info in itertools.chain([first] if first else [], objects):
            self._arrive(url[len(self.root) + 1 :], (url, _size(info), remote_identity(info)))
        while self._waiting:
            self._decide(*self._waiting.popleft()[1:])
        self._end()
        return self

    def _arrive(self, rel: str, entry: Entry) -> None:
        """One object of the listing: decide every waiting object (and this one) it lets through."""
        path = PurePosixPath(rel)
        if PREFIX in path.parts:
            return
        if path.name in (BAG_MARKER, DATASET_MARKER):
            self._marked.add(_parent(rel))
        folders = [str(p) for p in path.parents if str(p) != "."]
        self._waiting.append((max((f"{f}/{BAG_MARKER}" for f in folders), default=""), rel, entry))
        while self._waiting and self._waiting[0][0] <= rel:
            self._decide(*self._waiting.popleft()[1:])

    def _decide(self, rel: str, entry: Entry) -> None:
        """Where a decided object goes: its bag or dataset folder, the scan files, a log, or skipped."""
        while self._jsons and self._jsons[0][0] < rel:  # passed its pcap's key: no pcap beside it
            self._skip(*heapq.heappop(self._jsons)[1:])
        if self._bag is not None and not _under(rel, self._bag[0]):
            self._add_folder(*self._bag)
            self._bag = None
        marked = next((str(p) for p in reversed(PurePosixPath(rel).parents) if str(p) in self._marked), None)
        name = PurePosixPath(rel).name
        if marked is not None:
            self._bag = self._bag or (marked, [])
            self._bag[1].append((rel, entry))
        elif is_scan_file(name):
            self._scans[rel] = entry
        elif is_log_file(name):
            self._file_log(rel, entry)
        elif name.startswith("."):
            return
        elif name.endswith(PCAP_SIDECAR):  # a pcap's metadata if NAME.pcap follows (it sorts after)
            heapq.heappush(self._jsons, (rel[: -len(PCAP_SIDECAR)] + ".pcap", rel, entry))
        else:
            self._skip(rel, entry)

    def _file_log(self, rel: str, entry: Entry) -> None:
        """A log file, with the metadata JSON listed just before it when it is a pcap."""
        side: tuple[str, ...] = ()
        if rel.endswith(".pcap") and self._jsons and self._jsons[0][0] == rel:
            side = (heapq.heappop(self._jsons)[2][0],)
        url, size, identity = entry
        self.logs.append(LogInput(url, rel, size, identity, sidecars=side))

    def _skip(self, rel: str, entry: Entry) -> None:
        self.skipped_count += 1
        if len(self.skipped) < SHOWN_SKIPPED:
            name = PurePosixPath(rel).name
            reason = REMOTE_PARQUET if name.endswith(".parquet") else skip_reason(name)
            self.skipped.append(Skipped(entry[0], reason))

    def _end(self) -> None:
        """The last bag folder, the scan-file folders (the outermost holding scan files) and the
        JSON files no pcap came beside; the logs in key order."""
        if self._bag is not None:
            self._add_folder(*self._bag)
        folders = _outermost({_parent(r) for r in self._scans})
        members: dict[str, list[tuple[str, Entry]]] = {f: [] for f in folders}
        holders = set(folders)
        for rel, entry in self._scans.items():
            members[str(_folder_of(rel, holders))].append((rel, entry))
        for folder in folders:
            self._add_folder(folder, members[folder])
        for _, rel, entry in sorted(self._jsons):
            self._skip(rel, entry)
        self.logs.sort(key=lambda log: log.rel)

    def _add_folder(self, folder: str, members: list[tuple[str, Entry]]) -> None:
        rel = folder if folder != "." else self.root.rsplit("/", 1)[-1]
        objs = [e for _, e in sorted(members)]
        self.logs.append(
            LogInput(
                f"{self.root}/{folder}" if folder != "." else self.root,
                rel,
                sum(o[1] for o in objs),
                ",".join(o[2] for o in objs),
                tuple(o[0] for o in objs),
            )
        )
