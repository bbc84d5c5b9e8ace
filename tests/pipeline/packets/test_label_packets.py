"""End to end: ``harpnext label`` and ``harpnext info`` on packet logs and pcaps.

The labelled cloud lands on ``<packet topic>/labelled`` (pcap: ``<cloud topic>/labelled``) as a
PointCloud2 in the log's profile with x, y, z, intensity, ring, time, label, score; every input
message, the packets included, is copied byte for byte.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.pointcloud import PointCloud2Codec
from tests.helpers.logs import make_weights, read_mcap
from tests.helpers.packets import (
    OUSTER_SAMPLE,
    ouster_packets,
    synthetic_ouster,
    vlp16_scans,
    write_ouster_bag,
    write_velodyne_mcap,
)
from tests.helpers.training import MICRO_PRESET

FIELDS = ("x", "y", "z", "intensity", "ring", "time", "label", "score", "rgb")  # rgb: class colours


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", MICRO_PRESET)


def _label(inp, out, weights, *extra) -> int:
    return main(
        ["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu", "-q", *extra]
    )


def _input_messages(path):
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        return [(c.topic, int(t), bytes(d)) for c, t, d in r.messages()]


def test_velodyne_mcap_labelled_end_to_end(tmp_path, weights, capsys):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    inp, out = tmp_path / "vlp16.mcap", tmp_path / "out.mcap"
    write_velodyne_mcap(inp, vlp16_scans(rotations=1))
    assert _label(inp, out, weights) == 0
    got, want = read_mcap(out), read_mcap(inp)
    assert got["profile"] == "ros2"
    copied = [m for m in got["messages"] if not m[0].endswith("/labelled")]
    assert copied == want["messages"]  # packets and chatter byte-identical, same times and sequence
    (lab,) = [m for m in got["messages"] if m[0] == "/velodyne_packets/labelled"]
    assert lab[1] == "sensor_msgs/msg/PointCloud2" and lab[2] == "cdr"
    assert lab[3] == want["messages"][0][3]  # stamped with its packets' log time
    cloud = PointCloud2Codec(cdr=True).decode(lab[6])
    assert cloud.field_names == FIELDS
    assert cloud.num_points == 28_800
    assert cloud.column("label").max() < 255 or np.isnan(cloud.column("x")).all()
    meta = got["metadata"]["harpnext"]
    assert json.loads(meta["topics"]) == {"/velodyne_packets": "/velodyne_packets/labelled"}
    assert json.loads(meta["sensors"])["/velodyne_packets"]["model"] == "VLP16"

    capsys.readouterr()
    assert main(["info", str(inp)]) == 0
    text = capsys.readouterr().out
    assert "/velodyne_packets  velodyne_msgs/msg/VelodyneScan" in text and "[LiDAR]" in text
    assert "sensor: Velodyne VLP16, 16 beams, 1800 columns per rotation, rotation rate 10 Hz" in text
    assert main(["info", str(inp), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    (t,) = [t for t in info["topics"] if t["topic"] == "/velodyne_packets"]
    assert t["lidar"] and t["sensor"]["beams"] == 16 and t["cloud"]["rotations"] == 1


@pytest.mark.ouster
def test_ouster_ros1_bag_labelled_into_a_ros1_mcap(tmp_path, weights):
    pytest.importorskip("ouster.sdk", reason="the ouster extra is not installed")
    meta, packets, expected = synthetic_ouster(frames=1, partial=0)
    inp, out = tmp_path / "os.bag", tmp_path / "out.mcap"
    write_ouster_bag(inp, packets, meta, ros1=True)
    assert _label(inp, out, weights) == 0
    got = read_mcap(out)
    assert got["profile"] == "ros1"
    copied = [(m[0], m[3], m[6]) for m in got["messages"] if not m[0].endswith("/labelled")]
    assert sorted(copied) == sorted(_input_messages(inp))  # packets, IMU packets, metadata: unchanged
    (lab,) = [m for m in got["messages"] if m[0] == "/os_node/lidar_packets/labelled"]
    assert lab[1] == "sensor_msgs/PointCloud2" and lab[2] == "ros1"
    cloud = PointCloud2Codec(cdr=False).decode(lab[6])
    assert cloud.field_names == FIELDS and (cloud.height, cloud.width) == (64, 1024)
    x, label = cloud.column("x"), cloud.column("label")
    assert np.isfinite(x).sum() == np.isfinite(expected[0][..., 0]).sum()
    assert (label[~np.isfinite(x)] == 255).all()  # no return: NaN point, ignore label


@pytest.mark.ouster
def test_ouster_pcap_becomes_an_mcap_of_clouds_and_labels(shared, tmp_path, weights, capsys):
    pytest.importorskip("ouster.sdk", reason="the ouster extra is not installed")
    pcap = shared / "samples" / (OUSTER_SAMPLE + ".pcap")
    out = tmp_path / "out.mcap"
    assert _label(pcap, out, weights) == 0  # the JSON beside the pcap is found by its name
    got = read_mcap(out)
    topics = [m[0] for m in got["messages"]]
    assert topics == ["/ouster/points", "/ouster/points/labelled"]
    assert PointCloud2Codec(cdr=True).decode(got["messages"][1][6]).field_names == FIELDS
    assert got["metadata"]["harpnext"]["source_container"] == "pcap"
    capsys.readouterr()
    assert main(["info", str(pcap)]) == 0
    assert "sensor: Ouster OS-2-32-U0, 32 beams, 1024 columns per rotation" in capsys.readouterr().out


@pytest.mark.ouster
def test_ouster_packets_without_metadata_exit_1_with_the_option_named(shared, tmp_path, weights, capsys):
    pytest.importorskip("ouster.sdk", reason="the ouster extra is not installed")
    inp, out = tmp_path / "os.bag", tmp_path / "out.mcap"
    write_ouster_bag(inp, ouster_packets(shared)[:8], None, ros1=True)
    capsys.readouterr()
    assert _label(inp, out, weights) == 1
    err = capsys.readouterr().err
    assert "no sensor metadata" in err and "--sensor-metadata" in err and "Traceback" not in err
    assert not out.exists()


def test_unreadable_sensor_metadata_exits_1_and_leaves_nothing(tmp_path, weights, capsys):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    inp, out = tmp_path / "vlp16.mcap", tmp_path / "out" / "o.mcap"
    out.parent.mkdir()
    write_velodyne_mcap(inp, vlp16_scans(rotations=1))
    capsys.readouterr()
    assert _label(inp, out, weights, "--sensor-metadata", str(tmp_path / "missing.json")) == 1
    err = capsys.readouterr().err
    assert "missing.json: cannot read the sensor metadata" in err and "Traceback" not in err
    assert list(out.parent.iterdir()) == []


def test_a_ros2_bag_without_definitions_labels_into_channels_mcaps_decoders_read(shared, tmp_path, weights):
    """The VLP-16 sample bag embeds no message definitions: the output's VelodyneScan schema is the
    definition we know (it was copied empty, and mcap's ros2 decoder refused the channel)."""
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from tests.helpers.packets import VELODYNE_SAMPLE

    out = tmp_path / "out.mcap"
    assert _label(shared / "samples" / VELODYNE_SAMPLE, out, weights) == 0
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        decoded = [(ch.topic, msg) for _, ch, _, msg in reader.iter_decoded_messages()]
    scan = schemas["velodyne_msgs/msg/VelodyneScan"]
    assert scan.encoding == "ros2msg" and b"uint8[1206] data" in scan.data
    assert len(decoded) == 8 and {t for t, _ in decoded} == {
        "/velodyne_packets",
        "/velodyne_packets/labelled",
    }
    assert all(len(m.packets) > 100 for t, m in decoded if t == "/velodyne_packets")


def test_hesai_packets_are_named_not_called_no_point_clouds(tmp_path, weights, capsys):
    from mcap.writer import Writer

    inp = tmp_path / "hesai.mcap"
    with open(inp, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = w.register_schema("pandar_msgs/msg/PandarScan", "ros2msg", b"std_msgs/Header header\n")
        cid = w.register_channel("/pandar_packets", "cdr", sid)
        for i in range(3):
            w.add_message(cid, log_time=i, publish_time=i, data=b"\0\1\0\0" + bytes(16))
        w.finish()
    capsys.readouterr()
    assert (
        main(["label", str(inp), "-o", str(tmp_path / "out.mcap"), "-w", str(weights), "--device", "cpu"])
        == 1
    )
    err = capsys.readouterr().err
    assert "pandar_msgs/msg/PandarScan messages are Hesai packets, which harpnext does not decode" in err


def test_sensor_model_and_calibration_reach_the_decoder(tmp_path, weights, capsys):
    """``--sensor-model`` and ``--calibration`` of ``label`` and ``info`` decide how packets decode."""
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    inp = tmp_path / "vlp16.mcap"
    write_velodyne_mcap(inp, vlp16_scans(rotations=1))
    assert _label(inp, tmp_path / "forced.mcap", weights, "--sensor-model", "VLP-16") == 0
    meta = read_mcap(tmp_path / "forced.mcap")["metadata"]["harpnext"]
    assert json.loads(meta["sensors"])["/velodyne_packets"]["model"] == "VLP16"

    capsys.readouterr()
    assert _label(inp, tmp_path / "bad.mcap", weights, "--sensor-model", "VLP-99") == 1
    assert "--sensor-model 'VLP-99'" in capsys.readouterr().err
    assert not (tmp_path / "bad.mcap").exists()
    assert _label(inp, tmp_path / "nocal.mcap", weights, "--calibration", str(tmp_path / "none.yaml")) == 1
    assert "none.yaml" in capsys.readouterr().err
    assert not (tmp_path / "nocal.mcap").exists()
    assert main(["info", str(inp), "--sensor-model", "HDL-32E"]) == 0  # the user's word wins
    assert "sensor: Velodyne HDL32E, 32 beams" in capsys.readouterr().out
