"""Parquet sink: one row per labelled scan in the scan schema, several scans per row group.

Scans are buffered and written together, up to ``scans_per_group`` scans per row group, fewer when
the buffered points reach ``points_per_group`` (250,000 points, about 8 MB of rows: seven or eight
nuScenes-sized scans), so what waits for a row group stays small beside the network's peak. After
each row group the sink hands the freed pages back: Arrow's memory pool (mimalloc or jemalloc, which
otherwise keep them) and glibc's heap. Arrow's ``ParquetWriter`` keeps every row group's footer
metadata (about 15 KB with our columns) in memory until the file is closed: one row group per scan
grew an hour-long drive's label job by about half a gigabyte, grouping divides that by the group
size. One row is still one scan; readers index (row group, row in group).

The schema comes from ``harpnext.data.scan_schema.scan_schema`` (the one definition the dataset
converters use too); its metadata and the ``label`` field's metadata carry the class names.
``intensity`` is in the preset's training scale (what the network saw); ``ring`` and ``time`` are
filled when the cloud has them (``time`` in seconds: a float ``time`` field as is, an integer
nanosecond ``t`` field divided by 1e9).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpnext.data.scan_schema import scan_schema
from harpnext.data.scan_table import DICTIONARY_COLUMNS, STATISTICS_COLUMNS, scan_table
from harpnext.inference.allocator import release_freed_memory
from pipeline.records import Record
from pipeline.sinks.atomic import open_output
from pipeline.sinks.base import LabelledScan

#: most scans buffered into one row group
SCANS_PER_GROUP = 32
#: a row group is written early once the buffered scans hold this many points (bounds the buffer:
#: about 31 bytes of row a point; the sink alone fed 100 nuScenes-sized scans peaked at 141 MiB RSS
#: with 32 of them a group, 107 MiB with this bound)
POINTS_PER_GROUP = 250_000


#: the ``harpnext`` record's keys a Parquet footer gets at commit: the intensity rules, the source's
#: notes and, with ``--temporal``, each topic's neighbour offsets, pose source and pose fallbacks
FOOTER_KEYS = ("intensity", "source_notes", "temporal_offsets", "pose_source", "pose_fallbacks")


def _optional_column(scan: LabelledScan, kind: str) -> np.ndarray | None:
    names = scan.cloud.field_names
    if kind == "ring":
        return scan.cloud.column("ring").astype(np.uint16) if "ring" in names else None
    if "time" in names and scan.cloud.column("time").dtype.kind == "f":
        return scan.cloud.column("time").astype(np.float32)
    if "t" in names and scan.cloud.column("t").dtype.kind in "ui":
        return (scan.cloud.column("t").astype(np.float64) * 1e-9).astype(np.float32)
    return None


class ParquetSink:
    """Writes ``path`` atomically; ``copy`` ignores the non-LiDAR records."""

    def __init__(
        self,
        path: str | Path,
        *,
        dataset: str,
        labelset: str,
        class_names: list[str] | tuple[str, ...],
        extra_metadata: dict[str, str] | None = None,
        overwrite: bool = False,
        compression: str = "zstd",
        compression_level: int | None = None,
        pose_for: Callable[[LabelledScan], np.ndarray | None] | None = None,
        scans_per_group: int = SCANS_PER_GROUP,
        points_per_group: int = POINTS_PER_GROUP,
    ):
        if scans_per_group < 1 or points_per_group < 1:
            raise ValueError("scans_per_group and points_per_group must be at least 1")
        self.path = Path(path)
        #: sensor-to-world 4x4 of a scan (from /tf or the dataset), or None; ``pose`` stays null without it
        self.pose_for = pose_for
        self.dataset = dataset
        self.schema = scan_schema(
            labelset=labelset, class_names=tuple(class_names), extra_metadata=extra_metadata
        )
        self._file = open_output(path, overwrite)  # a URL string: a multipart upload
        try:  # the sink aborts its output from here on; until it exists, this does
            self._writer = pq.ParquetWriter(
                self._file.file,
                self.schema,
                compression=None if compression == "none" else compression,
                compression_level=compression_level,  # None: pyarrow's default for the codec
                use_dictionary=DICTIONARY_COLUMNS,
                write_statistics=STATISTICS_COLUMNS,
            )
        except BaseException:
            self._file.abort()
            raise
        self.rows = 0
        self.scans_per_group = scans_per_group
        self.points_per_group = points_per_group
        self._pending: list[pa.Table] = []  # one-row tables not yet written
        self._pending_points = 0
        self.labelled_topics: dict[str, str] = {}  # rows, not topics: nothing is renamed

    @property
    def messages(self) -> int:
        """Rows written (one per labelled scan)."""
        return self.rows

    def copy(self, record: Record) -> None:
        pass

    def add_scan(self, scan: LabelledScan) -> None:
        table = scan_table(
            self.schema,
            dataset=self.dataset,
            sequence=scan.record.channel.topic,
            frame_index=scan.frame_index,
            timestamp_ns=scan.cloud.stamp_ns,
            frame_id=scan.cloud.frame_id,
            points=scan.points,
            topic=scan.record.channel.topic,
            log_time_ns=scan.record.log_time,
            ring=_optional_column(scan, "ring"),
            time=_optional_column(scan, "time"),
            labels=scan.labels,
            scores=scan.scores,
            pose=self.pose_for(scan) if self.pose_for is not None else None,
            mean_score=scan.mean_score,
            low_score_share=scan.low_score_share,
            entropy=scan.entropy,
        )
        self._pending.append(table)
        self._pending_points += int(scan.points.shape[0])
        self.rows += 1
        if len(self._pending) >= self.scans_per_group or self._pending_points >= self.points_per_group:
            self._flush()

    def _flush(self) -> None:
        """Write the buffered scans as one row group."""
        if not self._pending:
            return
        table = pa.concat_tables(self._pending)
        self._pending = []
        self._pending_points = 0
        self._writer.write_table(table, row_group_size=table.num_rows)
        del table
        pa.default_memory_pool().release_unused()  # mimalloc/jemalloc keep freed pages otherwise
        release_freed_memory()  # the row group's scans, kept, would fragment the heap (README: Memory)

    def commit(self, metadata: dict[str, str]) -> None:
        """Write what is buffered and what is known only now into the footer (``harpnext.<key>`` for
        the keys of ``FOOTER_KEYS`` the job gave), and move the file into place."""
        self._flush()
        known = {f"harpnext.{k}": metadata[k] for k in FOOTER_KEYS if metadata.get(k)}
        if known:
            self._writer.add_key_value_metadata(known)
        self._writer.close()
        self._file.commit()

    def abort(self) -> None:
        # the file is thrown away: whatever closing the half-written writer raises does not matter
        self._pending = []
        with contextlib.suppress(Exception):
            self._writer.close()
        self._file.abort()
