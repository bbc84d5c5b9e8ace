"""SemanticKITTI benchmark submission layout: ``OUT/sequences/<XX>/predictions/<NNNNNN>.label``.

Each ``.label`` file holds one little-endian uint32 per point of its scan, in the scan's point
order: the raw SemanticKITTI id of the predicted class (lower 16 bits; the instance bits are 0),
as the benchmark expects. The raw id of each class is its ``submission_id`` in
``schemas/labelsets/semantickitti19.json`` (the benchmark's inverse learning map); points the
network left out (255) are written as 0 (unlabelled). Sequence and file number come from the input
path (``sequences/08/velodyne/000123.bin``) or the dataset's sequence and frame index.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harpnext.errors import InputError
from harpnext.resources import load_json
from pipeline.records import Record
from pipeline.sinks.atomic_folder import AtomicFolder
from pipeline.sinks.base import LabelledScan
from pipeline.sources.scan_meta import ScanMetaSource


def submission_table(labelset: str) -> np.ndarray:
    """(256,) table: class id -> the id the benchmark wants (255 -> 0 for SemanticKITTI)."""
    data = load_json(f"labelsets/{labelset}.json")
    table = np.zeros(256, dtype=np.int64)
    for c in data["classes"]:
        if "submission_id" not in c:
            raise InputError(f"label set {labelset} has no submission ids")
        table[int(c["id"])] = int(c["submission_id"])
    return table


class SemanticKittiSink:
    """Writes one ``.label`` file per scan into an atomic output folder."""

    def __init__(self, path: str | Path, *, source: object, labelset: str, overwrite: bool = False):
        if labelset != "semantickitti19":
            raise InputError(
                f"the SemanticKITTI layout needs semantickitti weights (raw SemanticKITTI ids); "
                f"these weights predict {labelset}"
            )
        if not isinstance(source, ScanMetaSource):
            raise InputError("the SemanticKITTI layout is written for scan files or dataset inputs, not logs")
        self.path = Path(path)
        self.source = source
        self.table = submission_table(labelset).astype(np.uint32)
        self._folder = AtomicFolder(self.path, overwrite)
        self.messages = 0
        self.labelled_topics: dict[str, str] = {}
        self._written: set[Path] = set()

    def copy(self, record: Record) -> None:
        pass

    def add_scan(self, scan: LabelledScan) -> None:
        meta = self.source.scan_meta(scan.record.channel.topic, scan.record.sequence)
        sequence = meta.sequence if meta is not None else scan.record.channel.topic.strip("/")
        stem = meta.stem if meta is not None else f"{scan.frame_index:06d}"
        rel = Path("sequences") / sequence / "predictions" / f"{stem}.label"
        if rel in self._written:
            raise InputError(f"two scans map to {rel}; label one sequence folder at a time")
        self._written.add(rel)
        target = self._folder.tmp / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        self.table[scan.labels].astype("<u4").tofile(target)
        self.messages += 1

    def commit(self, metadata: dict[str, str]) -> None:
        self._folder.commit()

    def abort(self) -> None:
        self._folder.abort()
