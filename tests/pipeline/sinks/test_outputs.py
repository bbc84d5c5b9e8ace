"""Sinks without the network: atomic files, MCAP copy fidelity and compression, Parquet rows."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.pointcloud import codec_for, xyz_intensity
from pipeline.sinks import AtomicFile, LabelledScan, McapSink, ParquetSink, output_format
from pipeline.sources import MessageRecord, open_source
from tests.helpers.logs import (
    add_channel_metadata,
    make_cloud,
    read_mcap,
    read_mcap_layout,
    write_ros2_mcap,
)


def test_atomic_file_appears_only_on_commit(tmp_path):
    target = tmp_path / "out.bin"
    f = AtomicFile(target)
    f.file.write(b"abc")
    assert not target.exists() and f.tmp.exists()
    f.commit()
    assert target.read_bytes() == b"abc" and not f.tmp.exists()
    with pytest.raises(OutputExistsError):
        AtomicFile(target)
    g = AtomicFile(target, overwrite=True)
    g.file.write(b"new")
    g.abort()
    assert target.read_bytes() == b"abc" and sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]
    with pytest.raises(InputError):
        AtomicFile(tmp_path / "no" / "such" / "dir.bin")
    with pytest.raises(InputError):
        output_format(tmp_path / "x.csv")


def _scans(path):
    with open_source(path) as src:
        out = []
        for rec in src.records():
            if isinstance(rec, MessageRecord) and rec.channel.topic == "/points":
                ch = rec.channel
                codec = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
                cloud = codec.decode(rec.data)
                pts = xyz_intensity(cloud, "intensity", 255.0)
                n = cloud.num_points
                out.append(
                    (
                        rec,
                        LabelledScan(
                            rec,
                            cloud,
                            codec,
                            pts,
                            np.full(n, 3, np.uint8),
                            np.full(n, 0.25, np.float32),
                            sum(s is not None for _, s in out),
                        ),
                    )
                )
            else:
                out.append((rec, None))
        return src.profile, out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_mcap_sink_copies_everything_and_adds_labelled_topics(tmp_path, compression):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("padded", 64, seed=i) for i in range(2)]}, chatter=2)
    profile, items = _scans(inp)
    out = tmp_path / "out.mcap"
    sink = McapSink(out, profile=profile, library="test", compression=compression)
    for rec, scan in items:
        sink.copy(rec)
        if scan is not None:
            sink.add_scan(scan)
    sink.commit({"preset": "nuscenes"})
    res, ref = read_mcap(out), read_mcap(inp)
    assert res["profile"] == "ros2" and res["library"] == "test"
    assert [m for m in res["messages"] if m[0] != "/points/labelled"] == ref["messages"]
    assert len([m for m in res["messages"] if m[0] == "/points/labelled"]) == 2
    assert res["metadata"] == {**ref["metadata"], "harpnext": {"preset": "nuscenes"}}
    assert res["attachments"] == ref["attachments"]
    assert sink.labelled_topics == {"/points": "/points/labelled"}


@pytest.mark.parametrize(("compression", "chunks"), [("zstd", ["zstd"]), ("lz4", ["lz4"]), ("none", [""])])
def test_mcap_sink_keeps_schemas_channels_and_applies_compression(tmp_path, compression, chunks):
    plain = tmp_path / "plain.mcap"
    write_ros2_mcap(plain, {"/points": [make_cloud("padded", 64, seed=i) for i in range(2)]}, chatter=2)
    inp = tmp_path / "in.mcap"
    qos = {"offered_qos_profiles": "- history: 3\n  depth: 0\n  reliability: 1\n"}
    add_channel_metadata(plain, inp, {"/points": qos, "/chatter": {"note": "kept"}})
    profile, items = _scans(inp)
    out = tmp_path / "out.mcap"
    sink = McapSink(out, profile=profile, library="test", compression=compression)
    for rec, scan in items:
        sink.copy(rec)
        if scan is not None:
            sink.add_scan(scan)
    sink.commit({"preset": "nuscenes"})
    got, ref = read_mcap_layout(out), read_mcap_layout(inp)
    for topic, channel in ref["channels"].items():  # schema bytes, encodings and metadata kept
        assert got["channels"][topic] == channel, topic
    assert ref["channels"]["/points"][4] == qos and len(ref["channels"]["/points"][2]) > 100
    labelled = got["channels"]["/points/labelled"]
    assert labelled[0] == "sensor_msgs/msg/PointCloud2" and labelled[1] == "ros2msg" and labelled[2]
    assert got["chunk_compression"] == chunks


def test_mcap_sink_abort_leaves_nothing(tmp_path):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 16)]}, chatter=1)
    profile, items = _scans(inp)
    sink = McapSink(tmp_path / "out.mcap", profile=profile, library="test")
    for rec, _ in items:
        sink.copy(rec)
    sink.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


def test_parquet_sink_one_row_per_scan(tmp_path):
    inp = tmp_path / "in.mcap"
    clouds = [make_cloud("padded", 64, seed=i) for i in range(3)]
    write_ros2_mcap(inp, {"/points": clouds}, chatter=0)
    _, items = _scans(inp)
    sink = ParquetSink(
        tmp_path / "s.parquet",
        dataset="in",
        labelset="nuscenes16",
        class_names=[f"c{i}" for i in range(16)],
        extra_metadata={"harpnext.preset": "nuscenes"},
    )
    for rec, scan in items:
        sink.copy(rec)
        if scan is not None:
            sink.add_scan(scan)
    sink.commit({})
    f = pq.ParquetFile(tmp_path / "s.parquet")
    assert f.metadata.num_rows == 3 and f.metadata.num_row_groups == 1  # several scans per row group
    row = f.read_row_group(0).to_pylist()[1]
    assert row["frame_index"] == 1 and row["label"] == [3] * 64 and row["score"] == [0.25] * 64
    np.testing.assert_array_equal(
        np.array(row["time"], np.float32), np.linspace(0, 0.1, 64, dtype=np.float32)
    )
    assert row["ring"] == list(np.arange(64) % 32)
