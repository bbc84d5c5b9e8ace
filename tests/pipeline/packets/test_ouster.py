"""Ouster packets (PacketMsg in ROS 1 / ROS 2 bags, pcap) -> organised clouds, checked against
ouster-sdk's own XYZLut on a real OS-2-32 capture.

Needs the ``ouster`` extra (CI installs it); without it the module skips, the documented behaviour
of an install without the extra. The capture comes from ../shared (skipped cleanly without it);
the bags are written here from its packets with rosbags.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.errors import LogError
from pipeline.packets.assembler import ScanAssembler
from pipeline.pointcloud import PointCloud2Codec
from pipeline.sources import open_source
from tests.helpers.packets import OUSTER_SAMPLE, ouster_packets, write_ouster_bag

# The ouster extra pins rosbags 0.9.23, so CI runs these in a venv of their own (.ci/run: -m ouster)
pytestmark = pytest.mark.ouster
pytest.importorskip("ouster.sdk", reason="the ouster extra is not installed")


def reference_scans(shared) -> list[np.ndarray]:
    """Per scan, ouster-sdk's own result: XYZLut coordinates, destaggered, NaN where RANGE == 0."""
    from ouster.sdk import core
    from ouster.sdk import open_source as sdk_open

    base = shared / "samples" / OUSTER_SAMPLE
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src = sdk_open(
            str(base.parent / (base.name + ".pcap")), meta=[str(base.parent / (base.name + ".json"))]
        )
        info = src.sensor_info[0]
        lut = core.XYZLut(info)
        for frames in src:
            scan = frames[0]
            if scan is None:
                continue
            xyz = lut(scan)
            xyz[scan.field(core.ChanField.RANGE) == 0] = np.nan
            out.append(np.stack([core.destagger(info, xyz[..., i]) for i in range(3)], -1))
        src.close()
    return out


def _xyz(cloud) -> np.ndarray:
    return np.stack([cloud.column(c) for c in "xyz"], 1).reshape(cloud.height, cloud.width, 3)


def _check_against_reference(clouds, ref, cdr: bool):
    assert len(clouds) == len(ref) >= 1
    for rec, want in zip(clouds, ref, strict=True):
        cloud = PointCloud2Codec(cdr=cdr).decode(rec.data)
        assert (cloud.height, cloud.width) == (32, 1024)  # organised H x W
        got = _xyz(cloud)
        valid = np.isfinite(want).all(-1)
        assert (np.isfinite(got).all(-1) == valid).all()  # NaN exactly where there was no return
        assert valid.sum() == 28_541  # the sample's valid returns (RANGE > 0)
        assert np.abs(got[valid] - want[valid]).max() < 1e-3
        ring = cloud.column("ring").reshape(32, 1024)
        assert (ring == np.arange(32)[:, None]).all()
        t = cloud.column("time")
        assert t.min() == 0.0 and t.max() < 0.1


def _clouds(path, **kw):
    asm = ScanAssembler(**kw)
    out = []
    with open_source(path) as src:
        for rec in src.records():
            out += asm.expand(rec)
    out += asm.finish()
    return out, asm


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1-bag", "ros2-bag"])
def test_bag_of_packets_with_metadata_topic_matches_xyzlut(shared, tmp_path, ros1):
    base = shared / "samples" / OUSTER_SAMPLE
    meta = (base.parent / (base.name + ".json")).read_text()
    path = tmp_path / ("os.bag" if ros1 else "os")
    # metadata recorded after the packets: the packets wait for it
    write_ouster_bag(path, ouster_packets(shared), meta, ros1=ros1, metadata_first=not ros1)
    clouds, asm = _clouds(path)
    assert all(c.channel.topic == "/os_node/lidar_packets" for c in clouds)  # not the IMU topic
    _check_against_reference(clouds, reference_scans(shared), cdr=not ros1)
    desc = asm.describe()["/os_node/lidar_packets"]
    assert (desc.vendor, desc.model, desc.beams, desc.columns_per_rotation) == (
        "Ouster",
        "OS-2-32-U0",
        32,
        1024,
    )
    assert desc.rotation_hz == 20.0  # the metadata's lidar_mode is 1024x20


def test_sensor_metadata_file_replaces_a_missing_topic(shared, tmp_path):
    base = shared / "samples" / OUSTER_SAMPLE
    write_ouster_bag(tmp_path / "os.bag", ouster_packets(shared), None, ros1=True)
    with pytest.raises(LogError, match="no sensor metadata") as err:
        _clouds(tmp_path / "os.bag")
    assert "--sensor-metadata" in str(err.value)
    clouds, _ = _clouds(
        tmp_path / "os.bag", sensor_metadata=(base.parent / (base.name + ".json")).read_text()
    )
    _check_against_reference(clouds, reference_scans(shared), cdr=False)


def test_pcap_with_its_json_matches_xyzlut(shared):
    clouds, _ = _clouds(shared / "samples" / (OUSTER_SAMPLE + ".pcap"))
    assert clouds == []  # a pcap source yields clouds already: nothing left for the assembler
    with open_source(shared / "samples" / (OUSTER_SAMPLE + ".pcap")) as src:
        recs = list(src.records())
        assert src.container == "pcap" and src.library.startswith("ouster-sdk")
        assert src.sensors["/ouster/points"]["model"] == "OS-2-32-U0"
    assert {r.channel.topic for r in recs} == {"/ouster/points"}
    _check_against_reference(recs, reference_scans(shared), cdr=True)


# ------------------------------------------------------------- packets made by ouster-sdk: always run
@pytest.mark.parametrize("ros1", [True, False], ids=["ros1-bag", "ros2-bag"])
def test_sdk_made_packets_give_one_cloud_per_full_frame(tmp_path, ros1):
    from tests.helpers.packets import synthetic_ouster

    meta, packets, expected = synthetic_ouster(frames=2, partial=10)
    path = tmp_path / ("os.bag" if ros1 else "os")
    write_ouster_bag(path, packets, meta, ros1=ros1)
    clouds, asm = _clouds(path)
    assert len(clouds) == 2  # the 10 packets of a third frame are no full rotation
    for rec, want in zip(clouds, expected, strict=True):
        cloud = PointCloud2Codec(cdr=not ros1).decode(rec.data)
        assert (cloud.height, cloud.width) == (64, 1024)
        got = _xyz(cloud)
        valid = np.isfinite(want).all(-1)
        assert (np.isfinite(got).all(-1) == valid).all()
        assert np.abs(got[valid] - want[valid]).max() < 1e-3
        assert cloud.stamp_ns % 100_000_000 == 0 and 0.0999 < cloud.column("time").max() < 0.1
    assert clouds[0].log_time < clouds[1].log_time
    desc = asm.describe()["/os_node/lidar_packets"]
    assert (desc.model, desc.beams, desc.columns_per_rotation, desc.rotation_hz) == (
        "OS-1-64",
        64,
        1024,
        10.0,
    )


def test_info_reports_an_ouster_packet_bag_as_lidar(tmp_path, capsys):
    from pipeline.cli import main
    from tests.helpers.packets import synthetic_ouster

    meta, packets, _ = synthetic_ouster(frames=1, partial=0)
    write_ouster_bag(tmp_path / "os.bag", packets, meta, ros1=True)
    capsys.readouterr()
    assert main(["info", str(tmp_path / "os.bag")]) == 0
    out = capsys.readouterr().out
    assert "/os_node/lidar_packets  ouster_ros/PacketMsg" in out and "[LiDAR]" in out
    assert "sensor: Ouster OS-1-64, 64 beams, 1024 columns per rotation, rotation rate 10 Hz" in out
    assert "organised: yes (64 x 1024)" in out
