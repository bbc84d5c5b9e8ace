"""The one scan-table builder: arrays in, one row in the scan schema out, nulls where absent."""

import numpy as np
import pytest

from harpnext.data.scan_schema import scan_schema
from harpnext.data.scan_table import scan_table


def test_row_in_schema_with_nulls():
    schema = scan_schema(labelset="nuscenes16")
    pts = np.arange(12, dtype=np.float32).reshape(3, 4)
    t = scan_table(
        schema, dataset="d", sequence="s", frame_index=7, timestamp_ns=5, frame_id="lidar", points=pts
    )
    assert t.schema == schema and t.num_rows == 1
    row = t.to_pylist()[0]
    assert row["x"] == [0.0, 4.0, 8.0] and row["intensity"] == [3.0, 7.0, 11.0]
    assert row["frame_index"] == 7 and row["topic"] is None and row["log_time_ns"] is None
    assert row["pose"] is None and row["label"] is None and row["score"] is None and row["ring"] is None


def test_row_with_every_column():
    schema = scan_schema(labelset="nuscenes16")
    pts = np.ones((2, 4), np.float32)
    t = scan_table(
        schema,
        dataset="d",
        sequence="s",
        frame_index=0,
        timestamp_ns=1,
        frame_id="f",
        points=pts,
        topic="/points",
        log_time_ns=9,
        pose=np.eye(4),
        ring=np.array([1, 2], np.uint16),
        time=np.array([0.0, 0.1], np.float32),
        labels=np.array([3, 255], np.uint8),
        scores=np.array([0.5, 0.0], np.float32),
    )
    row = t.to_pylist()[0]
    assert row["topic"] == "/points" and row["log_time_ns"] == 9 and row["label"] == [3, 255]
    assert row["pose"] == np.eye(4).reshape(16).tolist() and row["ring"] == [1, 2]
    assert row["time"] == pytest.approx([0.0, 0.1]) and row["score"] == [0.5, 0.0]
