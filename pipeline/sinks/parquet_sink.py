"""Parquet sink: one row per labelled scan in the scan schema, one row group per scan.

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
from pipeline.sinks.atomic import AtomicFile
from pipeline.sinks.base import LabelledScan
from pipeline.sources.records import Record


def _list(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    values = np.ascontiguousarray(values)
    return pa.ListArray.from_arrays(pa.array([0, len(values)], pa.int32()), pa.array(values, type_))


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
        pose_for: Callable[[LabelledScan], np.ndarray | None] | None = None,
    ):
        self.path = Path(path)
        #: sensor-to-world 4x4 of a scan (from /tf or the dataset), or None; ``pose`` stays null without it
        self.pose_for = pose_for
        self.dataset = dataset
        self.schema = scan_schema(
            labelset=labelset, class_names=tuple(class_names), extra_metadata=extra_metadata
        )
        self._file = AtomicFile(self.path, overwrite)
        self._writer = pq.ParquetWriter(
            self._file.file, self.schema, compression=None if compression == "none" else compression
        )
        self.rows = 0
        self.labelled_topics: dict[str, str] = {}  # rows, not topics: nothing is renamed

    @property
    def messages(self) -> int:
        """Rows written (one per labelled scan)."""
        return self.rows

    def copy(self, record: Record) -> None:
        pass

    def add_scan(self, scan: LabelledScan) -> None:
        pts = scan.points
        ring, time = _optional_column(scan, "ring"), _optional_column(scan, "time")
        cols = {
            "dataset": pa.array([self.dataset]),
            "sequence": pa.array([scan.record.channel.topic]),
            "frame_index": pa.array([scan.frame_index], pa.int64()),
            "timestamp_ns": pa.array([scan.cloud.stamp_ns], pa.int64()),
            "frame_id": pa.array([scan.cloud.frame_id]),
            "topic": pa.array([scan.record.channel.topic]),
            "log_time_ns": pa.array([scan.record.log_time], pa.int64()),
            "pose": self._pose(scan),
            "x": _list(pts[:, 0], pa.float32()),
            "y": _list(pts[:, 1], pa.float32()),
            "z": _list(pts[:, 2], pa.float32()),
            "intensity": _list(pts[:, 3], pa.float32()),
            "ring": _list(ring, pa.uint16()) if ring is not None else pa.nulls(1, pa.list_(pa.uint16())),
            "time": _list(time, pa.float32()) if time is not None else pa.nulls(1, pa.list_(pa.float32())),
            "label": _list(scan.labels, pa.uint8()),
            "score": _list(scan.scores, pa.float32()),
            "mean_score": pa.array([scan.mean_score], pa.float32()),
            "low_score_share": pa.array([scan.low_score_share], pa.float32()),
            "entropy": (
                _list(scan.entropy, pa.float32())
                if scan.entropy is not None
                else pa.nulls(1, pa.list_(pa.float32()))
            ),
        }
        table = pa.Table.from_arrays(
            [cols[f.name] if f.name in cols else pa.nulls(1, f.type) for f in self.schema], schema=self.schema
        )
        self._writer.write_table(table)  # one call, one row group: random access to one scan
        self.rows += 1

    def _pose(self, scan: LabelledScan) -> pa.Array:
        pose = self.pose_for(scan) if self.pose_for is not None else None
        type_ = self.schema.field("pose").type
        if pose is None:
            return pa.nulls(1, type_)
        flat = np.asarray(pose, dtype=np.float64).reshape(16)
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float64()), 16).cast(type_)

    def commit(self, metadata: dict[str, str]) -> None:
        self._writer.close()
        self._file.commit()

    def abort(self) -> None:
        with contextlib.suppress(Exception):  # the file is being thrown away
            self._writer.close()
        self._file.abort()
