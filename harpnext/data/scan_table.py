"""One scan as one Arrow row in the scan schema (``harpnext.data.scan_schema``).

The single place that turns a scan's arrays into a row: the dataset writer
(``harpnext.data.writer.SequenceWriter``) and the label job's Parquet sink
(``pipeline.sinks.parquet_sink``) both call :func:`scan_table`, so a new column is added here once.
Checking the arrays (shapes, finiteness, label range) is the caller's business; this only lays them out.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

#: the columns worth dictionary-encoding: the repeated scalar strings. A per-point list gains nothing
#: from it and costs memory: the writer holds a dictionary column chunk's encoded pages (and the
#: dictionary's hash table) until the row group ends.
DICTIONARY_COLUMNS = ["dataset", "sequence", "frame_id", "topic"]
#: the columns whose row-group statistics are written (readers filter on them)
STATISTICS_COLUMNS = ["frame_index", "timestamp_ns"]


def _arrow_copy(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """``values`` copied into a buffer of Arrow's own memory pool, as an array of ``type_``.

    Not a zero-copy wrap of numpy memory: a row waiting in a sink's row group would pin its numpy
    blocks (and the network's output arrays) in the heap the network allocates from between scans,
    and those scattered blocks kept the heap from reusing its freed space (a 40-scan fp32 label job
    to Parquet peaked ~145 MiB higher with 32 scans per group waiting than with 8)."""
    dtype = np.dtype(type_.to_pandas_dtype())
    buf = pa.allocate_buffer(values.shape[0] * dtype.itemsize)
    np.frombuffer(buf, dtype=dtype)[:] = values
    return pa.Array.from_buffers(type_, values.shape[0], [None, buf])


def _list(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """A one-row list array holding ``values`` (copied into Arrow's memory)."""
    return pa.ListArray.from_arrays(pa.array([0, len(values)], type=pa.int32()), _arrow_copy(values, type_))


def _optional_list(values: np.ndarray | None, type_: pa.DataType) -> pa.Array:
    """``values`` as a one-row list array, or a null row."""
    return pa.nulls(1, type=pa.list_(type_)) if values is None else _list(values, type_)


def scan_table(
    schema: pa.Schema,
    *,
    dataset: str,
    sequence: str,
    frame_index: int,
    timestamp_ns: int,
    frame_id: str,
    points: np.ndarray,
    topic: str | None = None,
    log_time_ns: int | None = None,
    pose: np.ndarray | None = None,
    ring: np.ndarray | None = None,
    time: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    scores: np.ndarray | None = None,
    mean_score: float | None = None,
    low_score_share: float | None = None,
    entropy: np.ndarray | None = None,
) -> pa.Table:
    """A one-row table in ``schema`` (a ``scan_schema``): ``points`` (N, 4) x, y, z, intensity; the
    optional per-point arrays (N,) ``ring``, ``time`` (s), ``labels`` (class ids), ``scores``,
    ``entropy``; ``pose`` a 4x4 matrix; the scan's ``mean_score`` and ``low_score_share``. Missing
    values are nulls, and so is any column of ``schema`` this function does not know."""
    f32 = pa.float32()
    pose_arr = (
        pa.nulls(1, type=schema.field("pose").type)
        if pose is None
        else pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(pose, np.float64).reshape(16)), 16)
    )
    columns = {
        "dataset": pa.array([dataset], pa.string()),
        "sequence": pa.array([sequence], pa.string()),
        "frame_index": pa.array([int(frame_index)], pa.int64()),
        "timestamp_ns": pa.array([int(timestamp_ns)], pa.int64()),
        "frame_id": pa.array([str(frame_id)], pa.string()),
        "topic": pa.array([topic], pa.string()),
        "log_time_ns": pa.array([None if log_time_ns is None else int(log_time_ns)], pa.int64()),
        "pose": pose_arr,
        "x": _list(points[:, 0], f32),
        "y": _list(points[:, 1], f32),
        "z": _list(points[:, 2], f32),
        "intensity": _list(points[:, 3], f32),
        "ring": _optional_list(ring, pa.uint16()),
        "time": _optional_list(time, f32),
        "label": _optional_list(labels, pa.uint8()),
        "score": _optional_list(scores, f32),
        "mean_score": pa.array([mean_score], f32),
        "low_score_share": pa.array([low_score_share], f32),
        "entropy": _optional_list(entropy, f32),
    }
    return pa.Table.from_arrays(
        [columns[f.name] if f.name in columns else pa.nulls(1, f.type) for f in schema], schema=schema
    )
