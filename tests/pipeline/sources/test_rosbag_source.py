"""ROS 1 bags and ROS 2 bag folders (sqlite3, mcap) through rosbags, mapped onto the ROS profiles."""

from __future__ import annotations

import pytest

from pipeline.errors import CorruptLogError, LogError
from pipeline.pointcloud import codec_for
from pipeline.sources import MessageRecord, open_source
from pipeline.sources.ros1_stream import Ros1BagStreamSource
from tests.helpers.logs import make_cloud, write_ros1_bag, write_ros2_bag
from tests.helpers.shared import shared_dir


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
        with pytest.raises(CorruptLogError, match="byte"), open_source(path, salvage=True) as src:
            for r in src.records():
                got.append((r.channel.topic, r.log_time, bytes(r.data)))
                assert r.channel.schema.encoding == "ros1msg" and r.channel.message_encoding == "ros1"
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
    shared = shared_dir()
    bag = shared / "samples" / "velodyne-vlp16" / "1673400471837873222" if shared else None
    if bag is None or not bag.is_dir():
        pytest.skip("shared samples not present")
    _src, recs = _read(bag)
    assert len(recs) == 4 and {r.channel.topic for r in recs} == {"/velodyne_packets"}
    assert recs[0].channel.schema.name == "velodyne_msgs/msg/VelodyneScan"
    assert all(len(r.data) > 100_000 for r in recs)
