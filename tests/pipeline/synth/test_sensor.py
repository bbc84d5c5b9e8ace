"""Sensor presets and the scans they produce: beams, vertical FOV, ring and time fields, noise figures."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.synth.drive import Drive
from pipeline.synth.sensor import SENSORS, get_sensor


def test_presets_field_of_view():
    hdl32, hdl64, vlp16 = get_sensor("hdl32"), get_sensor("hdl64"), get_sensor("vlp16")
    assert (
        hdl32.beams == 32
        and hdl32.fov_up_deg == pytest.approx(10.0)
        and hdl32.fov_down_deg == pytest.approx(-30.0)
    )
    assert 1000 <= hdl32.columns <= 1100
    assert hdl64.beams == 64 and -25.0 <= hdl64.fov_down_deg <= -24.0 and 2.0 <= hdl64.fov_up_deg <= 3.0
    assert (
        vlp16.beams == 16
        and vlp16.fov_up_deg == pytest.approx(15.0)
        and vlp16.fov_down_deg == pytest.approx(-15.0)
    )
    for s in SENSORS.values():
        assert np.all(np.diff(s.elevations) > 0), "ring 0 is the lowest beam, rings ascend"
        assert np.allclose(np.linalg.norm(s.directions, axis=1), 1.0)
    with pytest.raises(KeyError):
        get_sensor("hdl128")


@pytest.mark.parametrize("name", ["hdl64", "vlp16"])
def test_scan_rings_follow_beam_elevations(name):
    sensor = get_sensor(name)
    scan = Drive(seed=5, scans=1, sensor=name).scan(0)
    p = scan.points
    el = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    assert scan.ring.dtype == np.uint16 and scan.ring.max() < sensor.beams
    # every point lies on its ring's cone (range noise moves points along the ray, not across)
    assert np.abs(el - np.asarray(sensor.elevations_deg)[scan.ring]).max() < 1e-3
    assert el.min() >= sensor.fov_down_deg - 1e-3 and el.max() <= sensor.fov_up_deg + 1e-3
    assert len(np.unique(scan.ring)) >= sensor.beams - 2  # nearly every beam sees something
    assert scan.time.dtype == np.float32
    assert scan.time.min() >= 0.0 and scan.time.max() < sensor.period
    assert np.all(np.diff(scan.time) >= 0), "points come in firing order"
    r = np.linalg.norm(p[:, :3], axis=1)
    assert r.min() > sensor.min_range and r.max() < sensor.max_range
    assert len(p) > 0.5 * sensor.beams * sensor.columns * 0.5


def test_hdl32_scan_shape_like_nuscenes():
    scan = Drive(seed=2, scans=1).scan(0)
    n = len(scan.points)
    assert 20_000 < n < 34_688 + 1, n  # a real nuScenes sweep has ~34.7k points
    i = scan.points[:, 3]
    assert i.min() >= 0 and i.max() <= 255 and np.all(i == np.rint(i))
    med = np.median(i)
    assert 3 <= med <= 30, med  # nuScenes: median intensity about 12
    assert np.percentile(i, 99.5) > 5 * med  # bright paint and retro-reflectors
    assert np.isfinite(scan.points).all()
