"""The fleet manifest under ``OUT/_harpnext/``: one status record per input, compacted to Parquet.

Each input that ends (done, failed or quarantined) gets ``records/<key>.json``, written whole and
atomically (a rename locally, one PUT on an object store: nothing is ever appended). At the end of a
run every record is compacted into ``manifest.parquet`` and the record files it holds are removed.
Reading the manifest takes ``manifest.parquet`` and then the records, newer records winning, so a
run killed at any point (even during compaction) leaves a readable manifest.

An input is skipped by a later run when a done record has the same input path, size, identity
(mtime or ETag), weights sha256 and settings hash.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from pipeline.fleet.layout import MANIFEST, PREFIX, RECORDS, REPORT
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.result import LogResult
from pipeline.fleet.storage import Store

__all__ = [  # the layout's names are imported from here too
    "DONE",
    "FAILED",
    "MANIFEST",
    "PREFIX",
    "QUARANTINED",
    "RECORDS",
    "REPORT",
    "Manifest",
    "Record",
    "record_key",
    "settings_hash",
]

DONE, FAILED, QUARANTINED = "done", "failed", "quarantined"


@dataclass
class Record(LogResult):
    """What happened to one input (the manifest row): its identity, its status, then its result."""

    input: str
    rel: str
    size: int
    identity: str
    weights_sha256: str
    settings_hash: str
    status: str
    attempts: int = 0
    finished_at: float = 0.0

    def matches(self, log: LogInput, weights_sha256: str, settings_hash: str) -> bool:
        """True when this record is of ``log`` as it is now, labelled with these weights and settings."""
        return (
            self.input == log.uri
            and self.size == log.size
            and self.identity == log.identity
            and self.weights_sha256 == weights_sha256
            and self.settings_hash == settings_hash
        )


def settings_hash(settings: Mapping[str, Any]) -> str:
    """A short hash of the settings that change outputs (never the device, batch size or workers)."""
    blob = json.dumps(settings, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def record_key(rel: str) -> str:
    """The record file of input ``rel``: unique by a hash of ``rel``, readable by its tail."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in rel)[-60:]
    return f"{RECORDS}/{hashlib.sha256(rel.encode()).hexdigest()[:16]}-{safe}.json"


class Manifest:
    """Records of one output root: read once at start, written as inputs end, compacted at the end."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.records: dict[str, Record] = {}

    def load(self) -> dict[str, Record]:
        """Every input's latest record: ``manifest.parquet``, then the record files, newer winning."""
        self.records = {}
        if self.store.exists(MANIFEST):
            import pyarrow.parquet as pq

            table = pq.read_table(io.BytesIO(self.store.read_bytes(MANIFEST)))
            for row in table.to_pylist():
                row["review"] = json.loads(row.get("review") or "[]")
                rec = Record(**{f.name: row.get(f.name) for f in fields(Record) if f.name in row})
                self.records[rec.rel] = rec
        for key in self.store.list(RECORDS):
            if not key.endswith(".json"):
                continue
            try:
                rec = Record(**json.loads(self.store.read_bytes(key)))
            except (ValueError, TypeError):  # a record is written whole; anything else is not ours
                continue
            old = self.records.get(rec.rel)
            if old is None or rec.finished_at >= old.finished_at:
                self.records[rec.rel] = rec
        return self.records

    def write(self, rec: Record) -> None:
        """Keep ``rec`` and write its record file whole (the input's status survives a kill from now on)."""
        self.records[rec.rel] = rec
        self.store.write_text(record_key(rec.rel), json.dumps(asdict(rec)))

    def compact(self) -> None:
        """Write every record into ``manifest.parquet``, then drop the record files it now holds."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = []
        for rec in sorted(self.records.values(), key=lambda r: r.rel):
            row = asdict(rec)
            row["review"] = json.dumps(row["review"])
            rows.append(row)
        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pylist(rows, schema=_parquet_schema()), buf, compression="zstd")
        if self.store.remote:
            self.store.fs.pipe_file(self.store._path(MANIFEST), buf.getvalue())
        else:
            from harpnext.atomic import atomic_target

            with atomic_target(self.store._path(MANIFEST)) as tmp:
                tmp.write_bytes(buf.getvalue())
        for key in self.store.list(RECORDS):
            self.store.delete(key)


def _parquet_schema() -> Any:
    """The columns of ``manifest.parquet``, in this order (``review`` as JSON text)."""
    import pyarrow as pa

    return pa.schema(
        [
            ("input", pa.string()),
            ("rel", pa.string()),
            ("size", pa.int64()),
            ("identity", pa.string()),
            ("weights_sha256", pa.string()),
            ("settings_hash", pa.string()),
            ("status", pa.string()),
            ("output", pa.string()),
            ("scans", pa.int64()),
            ("points", pa.int64()),
            ("seconds", pa.float64()),
            ("worker", pa.string()),
            ("device", pa.string()),
            ("node", pa.string()),
            ("error", pa.string()),
            ("attempts", pa.int64()),
            ("finished_at", pa.float64()),
            ("class_counts", pa.list_(pa.int64())),
            ("review", pa.string()),
        ]
    )
