"""Scan files as a source: a file, a folder (searched recursively) or a glob of point files.

Formats: KITTI / SemanticKITTI ``.bin``, nuScenes ``.pcd.bin``, PCD, PLY, LAS/LAZ, ``.npy``/``.npz``
(readers in ``pipeline.scanfiles``). Each scan becomes one PointCloud2 record (ROS 2 CDR) on a
topic per sequence: ``/sequences/08`` for the SemanticKITTI layout, else ``/<folder name>``. Scans
are yielded in sorted path order; the header stamp is taken from a nuScenes file name
(microseconds) or set to 10 Hz steps, and the log time equals it.
"""

from __future__ import annotations

import glob
import re
from collections.abc import Iterator
from pathlib import Path

from pipeline.errors import LogError
from pipeline.pointcloud.message import cloud_channel, pointcloud2_cdr
from pipeline.records import MessageRecord, Record
from pipeline.scanfiles import SCAN_SUFFIXES, ScanPoints, format_of, parse_fields, read_scan_file
from pipeline.sources.base import ClosingSource
from pipeline.sources.scan_meta import ScanMeta, kitti_sequence

_GLOB = re.compile(r"[*?\[]")
_NUSCENES_STAMP = re.compile(r"__(\d{16})$")
_PERIOD_NS = 100_000_000


def is_glob(text: str) -> bool:
    return bool(_GLOB.search(text))


def scan_paths(spec: str | Path) -> list[Path]:
    """The scan files a file, folder or glob names, sorted; ``LogError`` when there are none."""
    text = str(spec)
    if is_glob(text) and not Path(text).exists():
        paths = [Path(p) for p in glob.glob(text, recursive=True)]
    elif Path(text).is_dir():
        paths = [p for p in Path(text).rglob("*") if p.is_file()]
    else:
        paths = [Path(text)]
    found = sorted(p for p in paths if format_of(p) is not None and p.is_file())
    if not found:
        raise LogError(f"{text}: no scan files ({', '.join(SCAN_SUFFIXES)})")
    return found


def is_scan_input(spec: str | Path) -> bool:
    """True if ``spec`` is a scan file, a glob, or a folder holding scan files (and no bag)."""
    text = str(spec)
    if is_glob(text) and not Path(text).exists():
        return True
    path = Path(text)
    if path.is_file():
        return format_of(path) is not None
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        return any(format_of(p) is not None for p in path.rglob("*") if p.is_file())
    return False


def _sequence(path: Path) -> str:
    return kitti_sequence(path) or path.parent.name or "scans"


def _topic(path: Path) -> str:
    seq = kitti_sequence(path)
    return f"/sequences/{seq}" if seq is not None else "/" + (path.parent.name or "scans")


def _stem(path: Path) -> str:
    name = path.name
    for suffix in SCAN_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


class ScanFilesSource(ClosingSource):
    """Scan files, read one at a time (memory: one scan)."""

    container = "scan-files"
    profile = "ros2"
    library = "harpnext scan files"

    def __init__(self, spec: str | Path, *, fields: str | None = None):
        self.path = Path(spec)
        self.fields = parse_fields(fields)
        self.paths = scan_paths(spec)
        self.formats = sorted({format_of(p) or "" for p in self.paths})
        self._done = 0
        self._meta: dict[tuple[str, int], ScanMeta] = {}
        self.fields_from: str = ""
        # read the first file now: a wrong layout is refused before anyone loads weights for it
        self._first: ScanPoints | None = None
        if self.paths:
            self._first = read_scan_file(self.paths[0], fields=self.fields)
        #: what the readers did that the user should hear (a LAS map recentred, 8-bit intensity)
        self.notes: list[str] = list(self._first.notes) if self._first is not None else []

    def scan_meta(self, topic: str, index: int) -> ScanMeta | None:
        return self._meta.get((topic, index))

    def records(self) -> Iterator[Record]:
        channels: dict[str, int] = {}
        counts: dict[str, int] = {}
        for i, path in enumerate(self.paths):
            first, self._first = self._first, None  # read once: a second pass re-reads the file
            scan = first if i == 0 and first is not None else read_scan_file(path, fields=self.fields)
            self.fields_from = scan.fields_from
            self.notes.extend(n for n in scan.notes if n not in self.notes)
            topic = _topic(path)
            cid = channels.setdefault(topic, len(channels) + 1)
            index = counts.get(topic, 0)
            counts[topic] = index + 1
            match = _NUSCENES_STAMP.search(_stem(path))
            stamp = int(match.group(1)) * 1000 if match else index * _PERIOD_NS
            self._meta[(topic, index)] = ScanMeta(sequence=_sequence(path), stem=_stem(path), path=path)
            data = pointcloud2_cdr(scan.points, scan.frame_id, stamp)
            self._done += 1
            yield MessageRecord(cloud_channel(cid, topic), stamp, stamp, index, data)

    def progress(self) -> float | None:
        return self._done / len(self.paths)
