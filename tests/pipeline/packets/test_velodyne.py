"""Velodyne packets (velodyne_msgs/VelodyneScan) -> clouds, checked against a real VLP-16's ground truth.

Needs the ``velodyne`` extra (CI installs it); without it the module skips, which is the documented
behaviour of an install without the extra. The sample bag and its decoded ground truth come from
../shared (skipped cleanly without it).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.errors import LogError
from pipeline.packets.assembler import ScanAssembler
from pipeline.pointcloud import PointCloud2Codec
from pipeline.sources import MessageRecord, open_source
from tests.helpers.packets import (
    VELODYNE_SAMPLE,
    VELODYNE_TRUTH,
    VELODYNE_TRUTH_LOG_TIME,
    read_pcd,
    velodyne_scans,
    write_velodyne_mcap,
    write_velodyne_ros1_bag,
)

pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")


def _clouds(path) -> tuple[list[MessageRecord], ScanAssembler]:
    asm = ScanAssembler()
    out = []
    with open_source(path) as src:
        for rec in src.records():
            out += asm.expand(rec)
    out += asm.finish()
    return out, asm


def nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from every row of ``a`` to its nearest row of ``b`` (both (N, 3))."""
    ta, tb = torch.from_numpy(a.astype(np.float32)), torch.from_numpy(b.astype(np.float32))
    return torch.cat(
        [torch.cdist(ta[i : i + 4096], tb).min(1).values for i in range(0, len(ta), 4096)]
    ).numpy()


def test_vlp16_scan_matches_its_ground_truth(shared):
    clouds, asm = _clouds(shared / "samples" / VELODYNE_SAMPLE)
    assert len(clouds) == 4  # one cloud per VelodyneScan message: the driver cut them at full rotations
    rec = next(c for c in clouds if c.log_time == VELODYNE_TRUTH_LOG_TIME)
    assert rec.channel.topic == "/velodyne_packets" and rec.channel.message_encoding == "cdr"
    cloud = PointCloud2Codec(cdr=True).decode(rec.data)
    assert cloud.field_names == ("x", "y", "z", "intensity", "ring", "time")
    ours = np.stack([cloud.column(c).astype(np.float64) for c in "xyz"], 1)
    truth = read_pcd(shared / "samples" / VELODYNE_TRUTH)
    assert len(truth) == 14_831
    assert abs(len(ours) - len(truth)) / len(truth) < 0.01  # measured: 14,816 vs 14,831
    d = nearest(truth, ours)
    # measured with the bundled VLP-16 calibration: 98.94 % within 2 cm (98.70 % with the library's
    # default one), 99.98 % within 5 cm, median 0; the rest are dual-return pairs that nebula (which
    # made the truth) and velodyne-decoder merge differently
    assert (d < 0.02).mean() >= 0.985
    assert (d < 0.05).mean() >= 0.999
    assert np.median(d) < 0.001
    ring, t = cloud.column("ring"), cloud.column("time")
    assert ring.max() <= 15 and np.unique(ring).size >= 15
    assert t.min() == 0.0 and 0.09 < t.max() < 0.11  # a 10 Hz rotation, seconds since the header stamp
    (desc,) = asm.describe().values()
    assert (desc.vendor, desc.model, desc.beams) == ("Velodyne", "VLP16", 16)
    assert 1700 < desc.columns_per_rotation < 1900 and desc.rotation_hz == pytest.approx(10.0, abs=0.3)


def test_mcap_and_ros1_bag_of_the_same_packets_give_the_same_clouds(shared, tmp_path):
    scans = velodyne_scans(shared)[:2]
    write_velodyne_mcap(tmp_path / "v.mcap", scans)
    write_velodyne_ros1_bag(tmp_path / "v.bag", scans)
    ref, _ = _clouds(shared / "samples" / VELODYNE_SAMPLE)
    mc, _ = _clouds(tmp_path / "v.mcap")
    bag, _ = _clouds(tmp_path / "v.bag")
    assert len(mc) == len(bag) == 2
    assert bag[0].channel.message_encoding == "ros1"  # a ROS 1 log gets ROS 1 clouds
    for a, b, c in zip(ref, mc, bag, strict=False):
        ca = PointCloud2Codec(cdr=True).decode(a.data)
        cb = PointCloud2Codec(cdr=True).decode(b.data)
        cc = PointCloud2Codec(cdr=False).decode(c.data)
        assert bytes(ca.raw) == bytes(cb.raw) == bytes(cc.raw)
        assert ca.stamp_ns == cb.stamp_ns == cc.stamp_ns


def test_a_damaged_scan_message_is_refused_in_one_line(shared, tmp_path):
    t, raw = velodyne_scans(shared)[0]
    asm = ScanAssembler()
    with open_source(shared / "samples" / VELODYNE_SAMPLE) as src:
        rec = next(iter(src.records()))
    bad = MessageRecord(rec.channel, t, t, 0, raw[: len(raw) // 3])
    with pytest.raises(LogError, match="cannot decode the velodyne_msgs/msg/VelodyneScan message on"):
        asm.expand(bad)


# ----------------------------------------------------------- packets made here: always run
@pytest.mark.parametrize("container", ["mcap", "ros1-bag"])
def test_made_vlp16_packets_decode_to_their_geometry(tmp_path, container):
    from tests.helpers.packets import VLP16_ELEVATION_DEG, vlp16_scans

    scans = vlp16_scans(rotations=2, distance_m=10.0)
    path = tmp_path / ("v.mcap" if container == "mcap" else "v.bag")
    (write_velodyne_mcap if container == "mcap" else write_velodyne_ros1_bag)(path, scans)
    clouds, asm = _clouds(path)
    assert [c.log_time for c in clouds] == [t for t, _ in scans]
    for rec in clouds:
        cloud = PointCloud2Codec(cdr=container == "mcap").decode(rec.data)
        assert cloud.num_points == 1800 * 16  # 75 packets x 12 blocks x 2 firings x 16 lasers
        xyz = np.stack([cloud.column(c).astype(np.float64) for c in "xyz"], 1)
        r = np.linalg.norm(xyz, axis=1)
        assert np.abs(r - 10.0).max() < 0.01
        ring = cloud.column("ring")
        elev = np.degrees(np.arcsin(xyz[:, 2] / r))
        for k, want in enumerate(sorted(VLP16_ELEVATION_DEG)):  # rings count up from the lowest beam
            assert np.abs(elev[ring == k] - want).max() < 0.05
        az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) % 360
        assert np.histogram(az, bins=72, range=(0, 360))[0].min() > 0
        t = cloud.column("time")
        assert t.min() == 0.0 and 0.099 < t.max() < 0.1
    (desc,) = asm.describe().values()
    assert (desc.model, desc.beams, desc.columns_per_rotation, desc.rotation_hz) == ("VLP16", 16, 1800, 10.0)


@pytest.mark.parametrize(("product_id", "model", "beams"), [(0x21, "HDL32E", 32), (0x28, "VLP32C", 32)])
def test_the_model_is_detected_from_the_packets(tmp_path, product_id, model, beams):
    from tests.helpers.packets import vlp16_scans

    write_velodyne_mcap(tmp_path / "v.mcap", vlp16_scans(rotations=1, product_id=product_id))
    clouds, asm = _clouds(tmp_path / "v.mcap")
    (desc,) = asm.describe().values()
    assert (desc.model, desc.beams) == (model, beams)
    cloud = PointCloud2Codec(cdr=True).decode(clouds[0].data)
    assert np.unique(cloud.column("ring")).size == beams


def test_vls128_is_detected_with_its_128_beams(tmp_path):
    from tests.helpers.packets import vls128_scan

    write_velodyne_mcap(tmp_path / "v.mcap", vls128_scan())
    clouds, asm = _clouds(tmp_path / "v.mcap")
    (desc,) = asm.describe().values()
    assert (desc.model, desc.beams) == ("VLS128", 128)
    cloud = PointCloud2Codec(cdr=True).decode(clouds[0].data)
    assert np.unique(cloud.column("ring")).size == 128
