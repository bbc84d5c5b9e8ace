"""The Parquet sink holds nothing of a written row group: what it keeps in Arrow's memory pool does
not grow with the number of row groups, so a long log's label job stays flat (benchmarks/README.md,
Memory)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.sinks.parquet_sink import ParquetSink
from tests.helpers.scans import labelled_scan

POINTS = 5_000


def _held_after_each_group(path: Path, groups: int) -> list[int]:
    """Arrow bytes allocated right after each of ``groups`` row groups of two scans."""
    sink = ParquetSink(
        path,
        dataset="ds",
        labelset="nuscenes16",
        class_names=[f"c{i}" for i in range(16)],
        points_per_group=2 * POINTS,
    )
    held = []
    for i in range(2 * groups):
        sink.add_scan(labelled_scan(np.arange(POINTS) % 16, sequence=i, frame_index=i))
        if i % 2 == 1:
            held.append(pa.total_allocated_bytes())
    sink.commit({})
    return held


def test_arrow_memory_after_a_row_group_does_not_grow_with_the_log(tmp_path: Path) -> None:
    """After each row group the sink's Arrow memory is back where it was after the first: the
    batch's rows and the writer's page buffers are freed, whatever the log's length (a row group of
    two 5,000-point scans holds ~310 kB of rows)."""
    held = _held_after_each_group(tmp_path / "out.parquet", groups=30)
    assert held[-1] - held[0] < 64 * 1024, held
    assert max(held) - min(held) < 64 * 1024, held
