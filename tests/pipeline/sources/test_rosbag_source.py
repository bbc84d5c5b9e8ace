"""ROS 1 bags and ROS 2 bag folders (sqlite3, mcap) through rosbags, mapped onto the ROS profiles."""

from __future__ import annotations

import pytest

from pipeline.errors import CorruptLogError, LogError
from pipeline.pointcloud import codec_for
from pipeline.sources import MessageRecord, open_source
from pipeline.sources.ros1_stream import Ros1BagStreamSource
from tests.helpers.logs import make_cloud, write_ros1_bag, write_ros2_bag
from tests.helpers.shared import VLP16_BAG, shared_path


def _clouds():
    return {
        "/points": [make_cloud("padded", 100, seed=1), make_cloud("padded", 120, seed=2)],
        "/org": [make_cloud("organised", 40, seed=3)],
    }


def _read(path):
    with open_source(path) as src:
        recs = [r for r in src.records() if isinstance(r, MessageRecord)]
        return src, recs


@pytest.mark.parametrize("form", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_bag_sources(tmp_path, form):
    clouds = _clouds()
    if form == "ros1":
        path = tmp_path / "drive.bag"
        written = write_ros1_bag(path, clouds)
    else:
        path = tmp_path / "drive"
        written = write_ros2_bag(path, clouds, storage=form.split("-")[1])
    src, recs = _read(path)
    ros1 = form == "ros1"
    assert src.container == ("ros1-bag" if ros1 else "ros2-bag")
    assert src.profile == ("ros1" if ros1 else "ros2")
    times = [r.log_time for r in recs]
    assert times == sorted(times) and len(recs) == len(written["lidar"]) + len(written["chatter"])
    assert all(r.publish_time == r.log_time for r in recs)
    pc = [r for r in recs if r.channel.topic == "/points"]
    ch = pc[0].channel
    assert ch.message_encoding == ("ros1" if ros1 else "cdr")
    assert ch.schema.name == ("sensor_msgs/PointCloud2" if ros1 else "sensor_msgs/msg/PointCloud2")
    assert ch.schema.encoding == ("ros1msg" if ros1 else "ros2msg")
    assert b"PointField" in ch.schema.data and b"uint32 point_step" in ch.schema.data
    codec = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
    decoded = [codec.decode(r.data) for r in pc]
    assert [d.num_points for d in decoded] == [100, 120]
    assert src.progress() == 1.0


def test_truncated_ros1_bag_fails_then_salvages_in_file_order(tmp_path):
    path = tmp_path / "drive.bag"
    clouds = {"/points": [make_cloud("plain", 100, seed=i) for i in range(6)]}
    write_ros1_bag(path, clouds, chatter=3, chunk_threshold=1500)  # several chunks
    _, full = _read(path)
    full = [(r.channel.topic, r.log_time, bytes(r.data)) for r in full]
    data = path.read_bytes()
    for frac in (0.5, 0.7, 0.85):
        path.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(CorruptLogError, match="--salvage"):
            open_source(path)
        got = []
        with open_source(path, salvage=True) as src:
            for r in src.records():
                got.append((r.channel.topic, r.log_time, bytes(r.data)))
                assert r.channel.schema.encoding == "ros1msg" and r.channel.message_encoding == "ros1"
            # the last damaged region runs to the cut (records inside a cut chunk may be recovered)
            assert src.damage and src.damage[-1].end == int(len(data) * frac)
        assert 0 < len(got) < len(full) and got == full[: len(got)]
    path.write_bytes(data)
    with Ros1BagStreamSource(path) as src:  # an intact bag read without its index: same messages
        assert [(r.channel.topic, r.log_time, bytes(r.data)) for r in src.records()] == full


def test_ros2_bag_with_corrupt_database(tmp_path):
    path = tmp_path / "drive"
    write_ros2_bag(path, _clouds())
    db = next(path.glob("*.db3"))
    db.write_bytes(b"garbage" * 100)
    with pytest.raises(LogError):
        _read(path)


def test_real_ros2_bag_without_message_definitions():
    bag = shared_path(VLP16_BAG)
    _src, recs = _read(bag)
    assert len(recs) == 4 and {r.channel.topic for r in recs} == {"/velodyne_packets"}
    assert recs[0].channel.schema.name == "velodyne_msgs/msg/VelodyneScan"
    assert all(len(r.data) > 100_000 for r in recs)


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_compressed_ros1_bag_reads_and_salvages(tmp_path, compression):
    plain, packed = tmp_path / "plain.bag", tmp_path / "packed.bag"
    clouds = {"/points": [make_cloud("plain", 100, seed=i) for i in range(6)]}
    write_ros1_bag(plain, clouds, chatter=3, chunk_threshold=1500)
    write_ros1_bag(packed, clouds, chatter=3, chunk_threshold=1500, compression=compression)
    assert compression.encode() in packed.read_bytes()  # the chunks really are compressed
    _, ref = _read(plain)
    ref = [(r.channel.topic, r.log_time, bytes(r.data)) for r in ref]
    _, got = _read(packed)  # indexed path (rosbags)
    assert [(r.channel.topic, r.log_time, bytes(r.data)) for r in got] == ref
    with Ros1BagStreamSource(packed) as src:  # our chunk-by-chunk reader decompresses them too
        assert [(r.channel.topic, r.log_time, bytes(r.data)) for r in src.records()] == ref
    data = packed.read_bytes()
    cut = int(len(data) * 0.7)
    packed.write_bytes(data[:cut])
    with open_source(packed, salvage=True) as src:
        got = [(r.channel.topic, r.log_time, bytes(r.data)) for r in src.records()]
        assert src.damage and src.damage[-1].end == cut  # the damage runs to the cut
    assert 0 < len(got) < len(ref) and got == ref[: len(got)]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("compression", ["file", "message"])
def test_compressed_ros2_bag_reads_every_message(tmp_path, storage, compression):
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    write_ros2_bag(plain, _clouds(), storage=storage)
    write_ros2_bag(packed, _clouds(), storage=storage, compression=compression)
    meta = (packed / "metadata.yaml").read_text()
    assert f"compression_mode: {compression}" in meta and "compression_format: zstd" in meta
    _, ref = _read(plain)
    _, got = _read(packed)
    assert [(r.channel.topic, r.log_time, bytes(r.data)) for r in got] == [
        (r.channel.topic, r.log_time, bytes(r.data)) for r in ref
    ]


def test_damaged_ros2_mcap_storage_salvages_every_complete_message(tmp_path):
    path = tmp_path / "drive"
    # rosbags closes a chunk after 1 MiB: clouds of 480 kB give several chunks to lose only one of
    clouds = {"/points": [make_cloud("plain", 30_000, seed=i) for i in range(6)]}
    write_ros2_bag(path, clouds, storage="mcap", chatter=3)
    _, ref = _read(path)
    ref = [(r.channel.topic, r.log_time, bytes(r.data)) for r in ref]
    [storage] = sorted(path.glob("*.mcap"))
    data = storage.read_bytes()
    cut = int(len(data) * 0.6)
    storage.write_bytes(data[:cut])  # cut in the middle: no summary, no footer
    with pytest.raises(CorruptLogError, match="--salvage"):
        open_source(path)
    with open_source(path, salvage=True) as src:
        assert src.container == "ros2-bag"
        got = [(r.channel.topic, r.log_time, bytes(r.data)) for r in src.records()]
        assert src.damage and src.damage[-1].end == cut
    assert 0 < len(got) < len(ref) and got == ref[: len(got)]
