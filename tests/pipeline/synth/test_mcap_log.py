"""``harpnext synth``: the ROS 2 MCAP it writes, read back with mcap / mcap_ros2 and rosbags, and its
errors."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.cli import main
from pipeline.synth.drive import Drive
from tests.helpers.synth import cloud_array, read_log


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("synth") / "drive.mcap"
    assert main(["synth", "--scans", "3", "-o", str(path), "--seed", "1", "--quiet"]) == 0
    return path


def test_topics_schemas_and_order(log_path):
    msgs = read_log(log_path)
    by_topic: dict[str, list] = {}
    for topic, schema, log_time, msg in msgs:
        by_topic.setdefault(topic, []).append((schema, log_time, msg))
    assert {t: by_topic[t][0][0] for t in by_topic} == {
        "/lidar/points": "sensor_msgs/msg/PointCloud2",
        "/lidar/points/ground_truth": "sensor_msgs/msg/PointCloud2",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/imu/data": "sensor_msgs/msg/Imu",
        "/rosout": "rcl_interfaces/msg/Log",
        "/driver/status": "std_msgs/msg/String",
    }
    assert (
        len(by_topic["/lidar/points"])
        == len(by_topic["/lidar/points/ground_truth"])
        == len(by_topic["/tf"])
        == 3
    )
    assert len(by_topic["/imu/data"]) == 30
    times = [m[2] for m in msgs]
    assert times == sorted(times), "messages are written in log-time order"
    tf = by_topic["/tf"][1][2].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == (
        "map",
        "base_link",
    ) and tf.transform.translation.x > 0.3
    static = {t.child_frame_id: t.header.frame_id for t in by_topic["/tf_static"][0][2].transforms}
    assert static["lidar"] == "base_link"
    from mcap.reader import make_reader

    with open(log_path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["harpnext.synth"]["seed"] == "1" and meta["harpnext.synth"]["sensor"] == "hdl32"


def test_pointcloud2_layout_and_ground_truth_alignment(log_path):
    clouds = [m for t, _, _, m in read_log(log_path, ["/lidar/points"])]
    truths = [m for t, _, _, m in read_log(log_path, ["/lidar/points/ground_truth"])]
    for cloud, truth in zip(clouds, truths, strict=False):
        assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
            ("x", 0, 7, 1),
            ("y", 4, 7, 1),
            ("z", 8, 7, 1),
            ("intensity", 12, 7, 1),
            ("ring", 16, 4, 1),
            ("time", 18, 7, 1),
        ]
        assert cloud.point_step == 22 and cloud.height == 1 and cloud.row_step == 22 * cloud.width
        assert not cloud.is_bigendian and cloud.header.frame_id == "lidar"
        assert [f.name for f in truth.fields] == [
            "x",
            "y",
            "z",
            "intensity",
            "ring",
            "time",
            "label",
        ]
        assert truth.fields[-1].datatype == 2 and truth.fields[-1].offset == 22 and truth.point_step == 23

        def stamp(m):
            return (m.header.stamp.sec, m.header.stamp.nanosec)

        assert stamp(truth) == stamp(cloud)
        assert truth.width == cloud.width
        a, b = cloud_array(cloud), cloud_array(truth)
        for name in ("x", "y", "z", "intensity", "ring", "time"):
            assert np.array_equal(a[name], b[name]), name
        assert np.all((b["label"] < 16) | (b["label"] == 255))  # 255: the ego car's roof (ignore)
        assert a["ring"].max() <= 31 and a["time"].min() >= 0.0 and a["time"].max() < 0.1
        assert a["intensity"].min() >= 0 and a["intensity"].max() <= 255
    # the log holds exactly what the simulator produced for that seed
    scan = Drive(seed=1, scans=3).scan(2)
    last = cloud_array(truths[2])
    assert np.array_equal(last["x"], scan.points[:, 0]) and np.array_equal(last["label"], scan.label)
    assert clouds[2].header.stamp.sec * 10**9 + clouds[2].header.stamp.nanosec == scan.stamp_ns


def test_cdr_decodes_with_rosbags_typestore(log_path):
    """An independent decoder (rosbags, with its own ROS 2 Humble types) reads the same bytes."""
    from mcap.reader import make_reader

    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(log_path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(
            topics=["/lidar/points", "/tf", "/imu/data"]
        ):
            msg = store.deserialize_cdr(message.data, schema.name)
            if channel.topic == "/lidar/points":
                assert msg.point_step == 22 and len(msg.data) == msg.row_step
                assert [f.name for f in msg.fields][-2:] == ["ring", "time"]


def test_bad_arguments_give_one_line_errors(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    cases = [
        ["--scans", "0", "-o", str(out)],
        ["--sensor", "hdl128", "-o", str(out)],
        [],
        ["-o", str(tmp_path / "missing" / "x.mcap")],
        ["-o", str(tmp_path)],
    ]
    for args in cases:
        capsys.readouterr()
        assert main(["synth", "--quiet", *args]) == 1, args
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_kept_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "drive.mcap"
    out.write_bytes(b"precious")
    assert main(["synth", "--scans", "1", "-o", str(out), "--quiet"]) == 1
    assert "exists" in capsys.readouterr().err and out.read_bytes() == b"precious"
    assert main(["synth", "--scans", "1", "-o", str(out), "--quiet", "--overwrite", "--sensor", "vlp16"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap"], "no temporary file left behind"
    cloud = next(m for _, _, _, m in read_log(out, ["/lidar/points"]))
    assert cloud_array(cloud)["ring"].max() <= 15


def test_failure_mid_drive_leaves_nothing_behind(tmp_path, monkeypatch, capsys):
    from pipeline.synth import drive as drive_mod

    real = drive_mod.Drive.scan

    def flaky(self, k):
        if k == 1:
            raise RuntimeError("simulated crash")
        return real(self, k)

    monkeypatch.setattr(drive_mod.Drive, "scan", flaky)
    out, root = tmp_path / "drive.mcap", tmp_path / "ds"
    assert main(["synth", "--scans", "3", "-o", str(out), "--dataset", str(root), "--quiet"]) == 3
    assert "simulated crash" in capsys.readouterr().err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] in ([], ["ds"])
    assert not any(p.is_file() for p in root.rglob("*")) if root.exists() else True


def test_same_seed_gives_a_byte_identical_log(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    for path, seed in ((a, 5), (b, 5), (c, 6)):
        assert main(["synth", "--scans", "1", "--seed", str(seed), "-o", str(path), "--quiet"]) == 0
    assert a.read_bytes() == b.read_bytes() and a.read_bytes() != c.read_bytes()
