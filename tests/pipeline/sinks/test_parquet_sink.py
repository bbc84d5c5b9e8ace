"""The Parquet sink column by column, read back with pyarrow: the scan schema and its metadata, the
optional ring/time columns, pose, scores and entropy, compression, grouping boundaries and abort."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from harpnext.data.scan_schema import scan_schema
from pipeline.errors import OutputExistsError
from pipeline.sinks.parquet_sink import POINTS_PER_GROUP, SCANS_PER_GROUP, ParquetSink
from tests.helpers.scans import cloud_points, labelled_scan

CLASSES = [f"c{i}" for i in range(16)]


def _sink(path, **kw):
    kw = {"dataset": "ds", "class_names": CLASSES, **kw}
    return ParquetSink(path, labelset="nuscenes16", **kw)


def _write(path, scans, **kw):
    sink = _sink(path, **kw)
    for s in scans:
        sink.add_scan(s)
    sink.commit({"ignored": "x"})
    return sink


def _groups(path):
    meta = pq.read_metadata(path)
    return [meta.row_group(g).num_rows for g in range(meta.num_row_groups)]


def test_grouping_defaults():
    assert (SCANS_PER_GROUP, POINTS_PER_GROUP) == (32, 250_000)


def test_row_groups_of_large_scans_stay_within_a_few_megabytes(tmp_path):
    """nuScenes-sized scans: a row group closes at about 8 MB of rows, not at 32 scans (~35 MB), so
    what waits for it stays small beside the network's peak; the rows read back unchanged."""
    n = 34_000
    scans = [
        labelled_scan(np.arange(n) % 16, sequence=i, frame_index=i, scores=np.full(n, i, np.float32))
        for i in range(10)
    ]
    path = tmp_path / "big.parquet"
    _write(path, scans)
    meta = pq.read_metadata(path)
    assert _groups(path) == [8, 2]  # 8 x 34,000 points pass 250,000
    assert max(meta.row_group(g).total_byte_size for g in range(meta.num_row_groups)) < 10 * 2**20
    table = pq.read_table(path, columns=["frame_index", "label", "score"])
    assert table.column("frame_index").to_pylist() == list(range(10))
    for i, scan in enumerate(scans):
        np.testing.assert_array_equal(table.column("label")[i].values.to_numpy(), scan.labels)
        np.testing.assert_array_equal(table.column("score")[i].values.to_numpy(), scan.scores)


@pytest.mark.parametrize("kw", [{"scans_per_group": 0}, {"points_per_group": 0}, {"scans_per_group": -1}])
def test_group_limits_below_one_are_refused(tmp_path, kw):
    with pytest.raises(ValueError, match=r"^scans_per_group and points_per_group must be at least 1$"):
        _sink(tmp_path / "s.parquet", **kw)
    assert list(tmp_path.iterdir()) == []


def test_a_limit_of_one_writes_one_scan_per_group(tmp_path):
    scans = [labelled_scan([1, 2], sequence=i, frame_index=i) for i in range(3)]
    _write(tmp_path / "a.parquet", scans, scans_per_group=1)
    _write(tmp_path / "b.parquet", scans, points_per_group=1)
    assert _groups(tmp_path / "a.parquet") == _groups(tmp_path / "b.parquet") == [1, 1, 1]


def test_a_group_closes_when_it_reaches_either_limit_exactly(tmp_path):
    scans = [labelled_scan([0] * 4, sequence=i, frame_index=i) for i in range(5)]  # 4 points each
    _write(tmp_path / "n.parquet", scans, scans_per_group=2)
    assert _groups(tmp_path / "n.parquet") == [2, 2, 1]
    _write(tmp_path / "p.parquet", scans, scans_per_group=32, points_per_group=8)
    assert _groups(tmp_path / "p.parquet") == [2, 2, 1]  # 8 points reached after two scans, counted afresh
    more = scans + [labelled_scan([0] * 4, sequence=i, frame_index=i) for i in range(5, 7)]
    _write(tmp_path / "q.parquet", more, scans_per_group=32, points_per_group=9)
    assert _groups(tmp_path / "q.parquet") == [3, 3, 1]  # each group's points start again at zero
    _write(tmp_path / "d.parquet", scans)  # defaults: one group
    assert _groups(tmp_path / "d.parquet") == [5]
    assert [r["frame_index"] for r in pq.read_table(tmp_path / "p.parquet").to_pylist()] == [0, 1, 2, 3, 4]


def test_an_empty_output_has_the_schema_and_no_rows(tmp_path):
    sink = _write(tmp_path / "s.parquet", [])
    assert sink.messages == 0 and sink.rows == 0
    f = pq.ParquetFile(tmp_path / "s.parquet")
    assert f.metadata.num_rows == 0 and f.metadata.num_row_groups == 0


def test_every_column_of_a_row(tmp_path):
    scan = labelled_scan(
        [3, 255, 0],
        topic="/lidar/top",
        sequence=4,
        frame_index=7,
        log_time=1_234,
        stamp_ns=5_678_000_000_001,
        frame_id="velo",
        scores=[0.5, 0.0, 1.0],
        entropy=np.array([0.1, 0.2, 0.3]),
        mean_score=0.75,
        low_score_share=0.25,
    )
    pose = np.arange(16, dtype=np.float64).reshape(4, 4) + 0.5
    asked = []

    def pose_for(s):
        asked.append(s)
        return pose

    path = tmp_path / "s.parquet"
    sink = _sink(str(path), dataset="drive-1", pose_for=pose_for)
    assert sink.path == path and sink.dataset == "drive-1" and sink.labelled_topics == {}
    sink.copy(scan.record)  # ignored: rows come from add_scan only
    assert sink.messages == 0
    sink.add_scan(scan)
    assert sink.messages == 1 and sink.rows == 1 and asked == [scan]
    assert not path.exists()
    sink.commit({})
    table = pq.read_table(path)
    assert table.schema.equals(scan_schema("nuscenes16", tuple(CLASSES)))  # names, types, nullability
    (row,) = table.to_pylist()
    assert row["dataset"] == "drive-1" and row["sequence"] == "/lidar/top" and row["topic"] == "/lidar/top"
    assert row["frame_index"] == 7 and row["timestamp_ns"] == 5_678_000_000_001
    assert row["frame_id"] == "velo" and row["log_time_ns"] == 1_234
    assert row["pose"] == list(pose.reshape(16))
    np.testing.assert_array_equal(np.stack([row[k] for k in ("x", "y", "z", "intensity")], 1), scan.points)
    assert row["label"] == [3, 255, 0] and row["score"] == [0.5, 0.0, 1.0]
    np.testing.assert_array_equal(np.array(row["entropy"], np.float32), np.float32([0.1, 0.2, 0.3]))
    assert row["mean_score"] == 0.75 and row["low_score_share"] == 0.25
    assert row["ring"] is None and row["time"] is None  # the cloud has neither
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.parquet"]


def test_without_pose_scores_or_entropy_those_are_null(tmp_path):
    _write(tmp_path / "s.parquet", [labelled_scan([1])])
    (row,) = pq.read_table(tmp_path / "s.parquet").to_pylist()
    assert row["pose"] is None and row["entropy"] is None
    assert row["mean_score"] is None and row["low_score_share"] is None


def test_the_schema_metadata_names_the_label_set_and_classes(tmp_path):
    extra = {"harpnext.preset": "nuscenes", "harpnext.weights": "abc"}
    _write(tmp_path / "s.parquet", [labelled_scan([1])], extra_metadata=extra)
    schema = pq.read_schema(tmp_path / "s.parquet")
    meta = {k.decode(): v.decode() for k, v in schema.metadata.items() if not k.startswith(b"ARROW")}
    assert meta["harpnext.labelset"] == "nuscenes16"
    assert json.loads(meta["harpnext.class_names"]) == CLASSES
    assert meta["harpnext.preset"] == "nuscenes" and meta["harpnext.weights"] == "abc"
    assert json.loads(schema.field("label").metadata[b"class_names"]) == CLASSES
    _write(tmp_path / "t.parquet", [labelled_scan([1])], class_names=tuple(CLASSES))
    assert (
        pq.read_schema(tmp_path / "t.parquet").metadata[b"harpnext.class_names"]
        == json.dumps(CLASSES).encode()
    )


def _time_scan(fields, values):
    pts = cloud_points(len(next(iter(values.values()))), extra=fields)
    for name, vals in values.items():
        pts[name] = vals
    return labelled_scan([0] * pts.shape[0], points=pts)


def _row(tmp_path, scan):
    _write(tmp_path / "s.parquet", [scan])
    return pq.read_table(tmp_path / "s.parquet").to_pylist()[0]


def test_ring_is_written_as_uint16(tmp_path):
    row = _row(tmp_path, _time_scan({"ring": "<u4"}, {"ring": [0, 7, 65535]}))
    assert row["ring"] == [0, 7, 65535] and row["time"] is None
    assert pq.read_schema(tmp_path / "s.parquet").field("ring").type == pa.list_(pa.uint16())


def test_a_float_time_field_is_seconds_as_is(tmp_path):
    row = _row(tmp_path, _time_scan({"time": "<f8", "t": "<u4"}, {"time": [0.0, 0.05, 0.1], "t": [9, 9, 9]}))
    np.testing.assert_array_equal(np.array(row["time"], np.float32), np.float32([0.0, 0.05, 0.1]))
    assert row["ring"] is None


@pytest.mark.parametrize("dtype", ["<u4", "<i4"])
def test_an_integer_t_field_is_nanoseconds(tmp_path, dtype):
    t = np.array([0, 1, 99_999_999, 16_777_217], dtype=np.int64)  # not exact in float32 before scaling
    row = _row(tmp_path, _time_scan({"t": dtype}, {"t": t}))
    np.testing.assert_array_equal(
        np.array(row["time"], np.float32), (t.astype(np.float64) * 1e-9).astype(np.float32)
    )
    assert row["time"][2] == pytest.approx(0.099999999, rel=1e-7)


def test_an_integer_time_field_falls_back_to_t(tmp_path):
    row = _row(tmp_path, _time_scan({"time": "<u4", "t": "<u4"}, {"time": [5, 6], "t": [2_000_000_000, 500]}))
    np.testing.assert_array_equal(np.array(row["time"], np.float32), np.float32([2.0, 5e-7]))


@pytest.mark.parametrize(
    ("fields", "values"), [({"time": "<u4"}, {"time": [5, 6]}), ({"t": "<f4"}, {"t": [0.5, 0.25]})]
)
def test_other_time_fields_give_no_time(tmp_path, fields, values):
    assert _row(tmp_path, _time_scan(fields, values))["time"] is None


@pytest.mark.parametrize(
    ("compression", "codec"), [(None, "ZSTD"), ("none", "UNCOMPRESSED"), ("snappy", "SNAPPY")]
)
def test_compression(tmp_path, compression, codec):
    kw = {} if compression is None else {"compression": compression}
    _write(tmp_path / "s.parquet", [labelled_scan([1] * 50)], **kw)
    meta = pq.read_metadata(tmp_path / "s.parquet")
    rg = meta.row_group(0)
    assert {rg.column(c).compression for c in range(rg.num_columns)} == {codec}


def test_the_output_is_checked_and_overwrite_replaces(tmp_path):
    path = tmp_path / "s.parquet"
    path.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        _sink(path)
    assert path.read_bytes() == b"old"
    _write(path, [labelled_scan([1, 2])], overwrite=True)
    assert pq.read_metadata(path).num_rows == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.parquet"]


def test_abort_after_a_written_group_keeps_the_old_file(tmp_path):
    path = tmp_path / "s.parquet"
    path.write_bytes(b"old")
    sink = _sink(path, overwrite=True, scans_per_group=1)
    sink.add_scan(labelled_scan([1]))  # one group written
    sink.add_scan(labelled_scan([2]))
    sink.abort()
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["s.parquet"]
    sink.abort()  # twice is harmless


def test_abort_after_the_output_stream_broke_still_removes_the_temporary(tmp_path):
    sink = _sink(tmp_path / "s.parquet", scans_per_group=1)
    sink.add_scan(labelled_scan([1]))
    sink._file.file.close()  # the stream under the writer is gone (as after a failed write): close() raises
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_the_job_metadata_known_at_commit_reaches_the_footer(tmp_path):
    """The intensity rule and the source's notes are known only after the scans: written at commit."""
    sink = _sink(tmp_path / "s.parquet")
    sink.add_scan(labelled_scan([1]))
    sink.commit(
        {"intensity": json.dumps({"/p": "intensity 0..1 x 255 -> 0..255"}), "source_notes": "", "x": "y"}
    )
    meta = pq.read_metadata(tmp_path / "s.parquet").metadata  # the footer's key-value pairs
    assert json.loads(meta[b"harpnext.intensity"]) == {"/p": "intensity 0..1 x 255 -> 0..255"}
    assert b"harpnext.source_notes" not in meta and b"harpnext.x" not in meta  # empty and unknown: left out


def test_only_the_scalar_strings_are_dictionary_encoded(tmp_path):
    """A dictionary-encoded per-point column keeps its encoded pages and hash table in memory until the
    row group ends (a 32-scan group of nuScenes-sized scans: ~17 MB more at every flush), and unique
    floats gain nothing from it."""
    scans = [labelled_scan(list(range(16)) * 20, sequence=i, frame_index=i) for i in range(4)]
    _write(tmp_path / "s.parquet", scans)
    group = pq.read_metadata(tmp_path / "s.parquet").row_group(0)
    dictionary = {
        group.column(i).path_in_schema.split(".")[0]
        for i in range(group.num_columns)
        if "RLE_DICTIONARY" in group.column(i).encodings or "PLAIN_DICTIONARY" in group.column(i).encodings
    }
    assert dictionary == {"dataset", "sequence", "frame_id", "topic"}
    stats = {group.column(i).path_in_schema for i in range(group.num_columns) if group.column(i).is_stats_set}
    assert stats == {"frame_index", "timestamp_ns"}


def test_a_waiting_row_holds_no_numpy_memory(tmp_path):
    """A row waiting for its row group holds copies in Arrow's pool, not the caller's arrays: numpy
    blocks pinned between scans kept the network's heap from reusing its freed space."""
    import weakref

    scan = labelled_scan(list(range(16)) * 4)
    refs = [weakref.ref(scan.labels), weakref.ref(scan.scores), weakref.ref(scan.points)]
    sink = _sink(tmp_path / "s.parquet")
    sink.add_scan(scan)
    del scan
    assert sink._pending and all(r() is None for r in refs)
    sink.commit({})
    assert pq.read_table(tmp_path / "s.parquet").column("label").to_pylist() == [list(range(16)) * 4]
