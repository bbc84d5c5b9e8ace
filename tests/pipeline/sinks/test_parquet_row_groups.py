"""The Parquet sink groups scans into row groups; every reader still sees one row per scan, in order."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from harpnext.data import ScanDataset
from pipeline.pointcloud import codec_for, xyz_intensity
from pipeline.review.labelled_log import iter_frames, open_labelled
from pipeline.sinks import LabelledScan, ParquetSink
from pipeline.sources import MessageRecord, open_source
from pipeline.sources.dataset_source import DatasetSource
from tests.helpers.logs import make_cloud, write_ros2_mcap

SCANS = 70


def _labelled_scans(path):
    """Every /points message of ``path`` as a LabelledScan; scan i is labelled ``i % 16``."""
    out = []
    with open_source(path) as src:
        for rec in src.records():
            if not (isinstance(rec, MessageRecord) and rec.channel.topic == "/points"):
                continue
            ch = rec.channel
            codec = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
            cloud = codec.decode(rec.data)
            n = cloud.num_points
            i = len(out)
            labels = np.full(n, i % 16, np.uint8)
            scores = np.linspace(0, 1, n, dtype=np.float32) + np.float32(i)
            out.append(
                LabelledScan(rec, cloud, codec, xyz_intensity(cloud, "intensity", 255.0), labels, scores, i)
            )
    return out


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    inp = tmp_path_factory.mktemp("log") / "in.mcap"
    # point counts vary per scan, so a row sliced from the wrong place would not match
    clouds = [make_cloud("padded", 8 + (i % 5), seed=i) for i in range(SCANS)]
    write_ros2_mcap(inp, {"/points": clouds}, chatter=0)
    out = _labelled_scans(inp)
    assert len(out) == SCANS
    return out


def _write(path, scans, **grouping):
    sink = ParquetSink(
        path, dataset="in", labelset="nuscenes16", class_names=[f"c{i}" for i in range(16)], **grouping
    )
    for scan in scans:
        sink.add_scan(scan)
    sink.commit({})
    return sink


def _check_reads_back(path, scans):
    rows = pq.read_table(path).to_pylist()
    assert len(rows) == len(scans)
    for i, (row, scan) in enumerate(zip(rows, scans, strict=True)):
        assert row["frame_index"] == i and row["timestamp_ns"] == scan.cloud.stamp_ns
        assert row["log_time_ns"] == scan.record.log_time and row["topic"] == "/points"
        np.testing.assert_array_equal(
            np.stack([row[k] for k in ("x", "y", "z", "intensity")], 1), scan.points
        )
        np.testing.assert_array_equal(np.array(row["label"], np.uint8), scan.labels)
        np.testing.assert_array_equal(np.array(row["score"], np.float32), scan.scores)
    ds = ScanDataset(path)
    assert len(ds) == len(scans)
    for i in range(len(scans)):  # index i is the i-th scan
        points, labels = ds[i]
        np.testing.assert_array_equal(points, scans[i].points)
        np.testing.assert_array_equal(labels, scans[i].labels)
    # random order too (the cached row group must not leak into another group's scan)
    for i in np.random.default_rng(0).permutation(len(scans))[:20]:
        full = ds.read_scan(int(i))
        assert full["frame_index"] == int(i)
        np.testing.assert_array_equal(full["score"], scans[int(i)].scores)
    np.testing.assert_array_equal(ds[-1][1], scans[-1].labels)
    # the render/report/export reader
    frames = list(iter_frames(open_labelled(path)))
    assert [f.index for f in frames] == list(range(len(scans)))
    for f, scan in zip(frames, scans, strict=True):
        np.testing.assert_array_equal(f.labels, scan.labels)


def test_sink_groups_scans_and_every_row_reads_back(tmp_path, scans):
    path = tmp_path / "s.parquet"
    assert _write(path, scans, scans_per_group=32).messages == SCANS
    meta = pq.read_metadata(path)
    assert meta.num_rows == SCANS
    assert [meta.row_group(g).num_rows for g in range(meta.num_row_groups)] == [32, 32, 6]
    _check_reads_back(path, scans)
    assert ScanDataset(path).locate(33) == ("s.parquet", 1, 1)


def test_sink_flushes_a_group_early_once_it_holds_enough_points(tmp_path, scans):
    path = tmp_path / "s.parquet"
    _write(path, scans[:10], scans_per_group=32, points_per_group=30)  # 8..12 points per scan
    meta = pq.read_metadata(path)
    sizes = [meta.row_group(g).num_rows for g in range(meta.num_row_groups)]
    assert sum(sizes) == 10 and 1 < len(sizes) < 10 and max(sizes) <= 4
    _check_reads_back(path, scans[:10])


def test_old_files_with_one_scan_per_row_group_still_read(tmp_path, scans):
    path = tmp_path / "old.parquet"
    _write(path, scans[:12], scans_per_group=1)
    meta = pq.read_metadata(path)
    assert meta.num_row_groups == 12 and meta.num_rows == 12
    _check_reads_back(path, scans[:12])


def test_abort_drops_the_buffered_scans(tmp_path, scans):
    path = tmp_path / "s.parquet"
    sink = ParquetSink(path, dataset="in", labelset="nuscenes16", class_names=[f"c{i}" for i in range(16)])
    for scan in scans[:5]:
        sink.add_scan(scan)
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_grouped_parquet_as_an_input_yields_every_scan_in_order(tmp_path, scans):
    path = tmp_path / "s.parquet"
    _write(path, scans, scans_per_group=32)
    with DatasetSource(path) as src:
        records = [r for r in src.records() if isinstance(r, MessageRecord)]
        assert len(records) == SCANS
        for k, (rec, scan) in enumerate(zip(records, scans, strict=True)):
            ch = rec.channel
            cloud = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding).decode(
                rec.data
            )
            assert cloud.stamp_ns == scan.cloud.stamp_ns
            xyz = np.stack([cloud.column(k) for k in "xyz"], 1).astype(np.float32)
            np.testing.assert_array_equal(xyz, scan.points[:, :3])
            np.testing.assert_array_equal(src.scan_meta(ch.topic, k).labels, scan.labels)


def test_each_row_group_hands_its_freed_buffers_back(tmp_path, scans, monkeypatch):
    # kept in the heap, a row group's irregular buffers fragment it (README: Memory), so the sink
    # releases them once the group is written: after scans 32 and 64, and at the commit
    import pipeline.sinks.parquet_sink as parquet_sink

    sink = ParquetSink(
        tmp_path / "s.parquet", dataset="in", labelset="nuscenes16", class_names=[f"c{i}" for i in range(16)]
    )
    released: list[tuple[int, int]] = []
    monkeypatch.setattr(
        parquet_sink, "release_freed_memory", lambda: released.append((sink.rows, len(sink._pending)))
    )
    for scan in scans:
        sink.add_scan(scan)
    sink.commit({})
    assert released == [(32, 0), (64, 0), (SCANS, 0)]
