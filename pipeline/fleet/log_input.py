"""One log of a fleet as discovery found it: where it is, its name under its root, its identity."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.fleet.storage import is_remote


@dataclass(frozen=True)
class LogInput:
    """One log of the fleet: where it is, what it is called under its root, and its identity."""

    uri: str  # local path or URL; a folder log (ROS 2 bag, scan files, dataset) is its folder
    rel: str  # '/'-separated path relative to the source root
    size: int  # bytes (all files of a folder log)
    identity: str  # mtime (local) or ETag (object store): a changed log is relabelled
    files: tuple[str, ...] = field(default=())  # remote folder log: the folder's object URLs
    sidecars: tuple[str, ...] = field(default=())  # remote pcap: its metadata JSON, fetched beside it

    @property
    def remote(self) -> bool:
        return is_remote(self.uri)
