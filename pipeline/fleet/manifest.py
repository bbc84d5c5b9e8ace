"""The fleet manifest under ``OUT/_harpnext/``: one status record per input, compacted to Parquet.

Each input that ends (done, failed or quarantined) gets ``records/<key>.json``, written whole and
atomically (a rename locally, one PUT on an object store: nothing is ever appended). At the end of a
run every record is compacted into ``manifest.parquet`` and the record files it holds are removed.
Reading the manifest merges ``manifest.parquet`` (its rows sorted by input) with the record files,
newer records winning, so a run killed at any point (even during compaction) leaves a readable
manifest. Both are streamed, one record at a time: a fleet of any size is read and compacted in
the memory of a batch of records.

An input is skipped by a later run when a done record has the same input path, size, identity
(mtime or ETag), weights sha256 and settings hash.
"""

from __future__ import annotations

import functools
import hashlib
import heapq
import io
import itertools
import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

from pipeline.fleet.layout import MANIFEST, PREFIX, RECORDS, REPORT
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.result import LogResult
from pipeline.fleet.storage import Store
from pipeline.fleet.streamed import streamed_write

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
    "Standing",
    "record_key",
    "settings_hash",
]

DONE, FAILED, QUARANTINED = "done", "failed", "quarantined"
BATCH = 256  # records per Parquet batch read or written: what compaction holds at a time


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
        return Standing.of(self).matches(log, weights_sha256, settings_hash)


#: the columns read for :meth:`Manifest.index`: a :class:`Standing`'s, and what the newest is found by
STANDING_COLUMNS = (
    "input", "rel", "size", "identity", "weights_sha256", "settings_hash", "status", "finished_at",
)  # fmt: skip


class Standing(NamedTuple):
    """What a later run needs of an input's latest record to skip it: its identity, key and status."""

    input: str
    size: int
    identity: str
    weights_sha256: str
    settings_hash: str
    status: str

    @classmethod
    def of(cls, rec: Record) -> Standing:
        return cls(rec.input, rec.size, rec.identity, rec.weights_sha256, rec.settings_hash, rec.status)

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
    """Records of one output root, streamed: written as inputs end, read back and compacted one by one.

    Nothing per input is kept here: :meth:`index` is what planning needs (a few fields per input),
    :meth:`iter_records` and :meth:`compact` go through the records one at a time, in ``rel`` order.
    """

    def __init__(self, store: Store) -> None:
        self.store = store

    def iter_records(self, columns: tuple[str, ...] | None = None) -> Iterator[Record]:
        """Every input's latest record, by ``rel``: ``manifest.parquet``'s rows and the record files merged.

        Of an input in both, the newer wins (the record file when equal). ``columns`` reads only
        those of the Parquet rows (the other result fields are left at their defaults).
        """
        files = self._record_files()
        merged = heapq.merge(self._parquet_records(columns), self._file_records(files), key=_rel)
        for _, group in itertools.groupby(merged, key=_rel):
            yield functools.reduce(_newer, group)

    def index(self) -> dict[str, Standing]:
        """What resuming needs of every input's latest record (not its results), by ``rel``."""
        return {rec.rel: Standing.of(rec) for rec in self.iter_records(STANDING_COLUMNS)}

    def load(self) -> dict[str, Record]:
        """Every input's latest record, whole, by ``rel`` (for a look at a small manifest; runs stream)."""
        return {rec.rel: rec for rec in self.iter_records()}

    def write(self, rec: Record) -> None:
        """Write ``rec``'s record file whole (the input's status survives a kill from now on)."""
        self.store.write_text(record_key(rec.rel), json.dumps(asdict(rec)))

    def compact(self, on_record: Callable[[Record], None] | None = None) -> None:
        """Stream every record into a new ``manifest.parquet``, then drop the record files it now holds.

        ``on_record`` sees each record as it is written (the report is built on the same pass).
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        merged = self.store.list(RECORDS)
        schema = _parquet_schema()
        with (
            streamed_write(self.store, MANIFEST) as fh,
            pq.ParquetWriter(fh, schema, compression="zstd") as pw,
        ):
            for rows in _batches(self.iter_records(), on_record):
                pw.write_table(pa.Table.from_pylist(rows, schema=schema))
        for key in merged:
            self.store.delete(key)

    def _parquet_records(self, columns: tuple[str, ...] | None) -> Iterator[Record]:
        if not self.store.exists(MANIFEST):
            return
        import pyarrow.parquet as pq

        parquet = pq.ParquetFile(io.BytesIO(self.store.read_bytes(MANIFEST)))
        names = [c for c in columns if c in parquet.schema_arrow.names] if columns else None
        for batch in parquet.iter_batches(batch_size=BATCH, columns=names):
            for row in batch.to_pylist():
                if "review" in row:
                    row["review"] = json.loads(row.get("review") or "[]")
                yield Record(**{f.name: row[f.name] for f in fields(Record) if f.name in row})

    def _record_files(self) -> list[tuple[str, str]]:
        """(rel, key) of every whole record file, by ``rel`` (each read once here, again when merged)."""
        found = []
        for key in self.store.list(RECORDS):
            rec = self._read_record(key)
            if rec is not None:
                found.append((rec.rel, key))
        return sorted(found)

    def _file_records(self, files: list[tuple[str, str]]) -> Iterator[Record]:
        for _, key in files:
            rec = self._read_record(key)
            if rec is not None:
                yield rec

    def _read_record(self, key: str) -> Record | None:
        if not key.endswith(".json"):
            return None
        try:
            return Record(**json.loads(self.store.read_bytes(key)))
        except (ValueError, TypeError, OSError):  # a record is written whole; anything else is not ours
            return None


def _rel(rec: Record) -> str:
    return rec.rel


def _newer(old: Record, new: Record) -> Record:
    """Of two records of one input (``new`` read after ``old``), the later; ``new`` when equal."""
    return new if new.finished_at >= old.finished_at else old


def _batches(records: Iterator[Record], on_record: Callable[[Record], None] | None) -> Iterator[list[dict]]:
    """``records`` as Parquet rows (``review`` as JSON text), :data:`BATCH` at a time."""
    rows: list[dict[str, Any]] = []
    for rec in records:
        if on_record is not None:
            on_record(rec)
        row = asdict(rec)
        row["review"] = json.dumps(row["review"])
        rows.append(row)
        if len(rows) >= BATCH:
            yield rows
            rows = []
    yield rows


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
