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
    Skipped,
    is_log_file,
    is_pcap_sidecar,
    is_scan_file,
    skip_reason,
)
from pipeline.fleet.layout import PREFIX
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.storage import remote_identity, walk_remote

REMOTE_PARQUET = "a Parquet object: name it as a source to label it (scan-schema Parquet)"


def _size(info: dict[str, Any]) -> int:
    return int(info.get("size") or 0)


def _parent(rel: str) -> str:
    return str(PurePosixPath(rel).parent)


def _under(rel: str, folder: str) -> bool:
    return folder == "." or rel.startswith(folder + "/")


def _outermost(folders: set[str]) -> list[str]:
    """The folders not inside another of them, sorted."""
    return sorted(f for f in folders if not any(o != f and _under(f, o) for o in folders))


class RemoteWalk:
    """One listing of a remote prefix: the logs found and the objects skipped."""

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.logs: list[LogInput] = []
        self.skipped: list[Skipped] = []

    def run(self) -> RemoteWalk:
        objects = list(walk_remote(self.uri))
        if len(objects) == 1 and objects[0][0] == self.uri:  # one object named exactly
            url, info = objects[0]
            self.logs.append(LogInput(url, url.rsplit("/", 1)[-1], _size(info), remote_identity(info)))
            return self
        self.root = self.uri.rstrip("/")
        entries = {url[len(self.root) + 1 :]: (url, info) for url, info in objects}
        entries = {r: e for r, e in entries.items() if PREFIX not in PurePosixPath(r).parts}
        taken = self._folder_logs(entries)
        self._file_logs({r: e for r, e in entries.items() if r not in taken})
        return self

    def _folder_logs(self, entries: dict[str, tuple[str, dict[str, Any]]]) -> set[str]:
        """Bag, dataset and scan-file folders as logs; returns the keys they hold."""
        marked = _outermost(
            {_parent(r) for r in entries if PurePosixPath(r).name in (BAG_MARKER, DATASET_MARKER)}
        )
        taken: set[str] = set()
        for folder in marked:
            members = [r for r in entries if _under(r, folder)]
            self._add_folder(folder, members, entries)
            taken.update(members)
        scans = _outermost(
            {_parent(r) for r in entries if r not in taken and is_scan_file(PurePosixPath(r).name)}
        )
        for folder in scans:
            members = [
                r
                for r in entries
                if r not in taken and _under(r, folder) and is_scan_file(PurePosixPath(r).name)
            ]
            self._add_folder(folder, members, entries)
            taken.update(members)
        return taken

    def _add_folder(
        self, folder: str, members: list[str], entries: dict[str, tuple[str, dict[str, Any]]]
    ) -> None:
        rel = folder if folder != "." else self.root.rsplit("/", 1)[-1]
        infos = [entries[r][1] for r in sorted(members)]
        self.logs.append(
            LogInput(
                f"{self.root}/{folder}" if folder != "." else self.root,
                rel,
                sum(_size(i) for i in infos),
                ",".join(remote_identity(i) for i in infos),
                tuple(entries[r][0] for r in sorted(members)),
            )
        )

    def _file_logs(self, entries: dict[str, tuple[str, dict[str, Any]]]) -> None:
        """The log files among ``entries`` (a pcap with its sidecar); the rest skipped."""
        by_folder: dict[str, set[str]] = {}
        for rel in entries:
            by_folder.setdefault(_parent(rel), set()).add(PurePosixPath(rel).name)
        for rel, (url, info) in sorted(entries.items()):
            name = PurePosixPath(rel).name
            siblings = by_folder[_parent(rel)]
            if is_log_file(name):
                json_rel = rel[: -len(".pcap")] + ".json" if name.endswith(".pcap") else ""
                side = (entries[json_rel][0],) if json_rel in entries else ()
                self.logs.append(LogInput(url, rel, _size(info), remote_identity(info), sidecars=side))
            elif name.startswith(".") or is_pcap_sidecar(name, siblings):
                continue
            else:
                reason = REMOTE_PARQUET if name.endswith(".parquet") else skip_reason(name)
                self.skipped.append(Skipped(url, reason))
