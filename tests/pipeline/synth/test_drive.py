"""Simulated drives: determinism, every nuScenes class present, plausible geometry, a moving ego."""

from __future__ import annotations

import numpy as np
import pytest

from harpnext.data.labelsets import get_labelset
from pipeline.synth.classes import (
    CONE,
    DRIVEABLE,
    MANMADE,
    OTHER_FLAT,
    PEDESTRIAN,
    SIDEWALK,
    TERRAIN,
    VEGETATION,
)
from pipeline.synth.drive import Drive


@pytest.fixture(scope="module")
def drive_scans():
    d = Drive(seed=3, scans=4)
    return d, [d.scan(k) for k in range(4)]


def test_same_seed_same_drive_other_seed_other_drive(drive_scans):
    _, scans = drive_scans
    again = Drive(seed=3, scans=4).scan(2)
    assert np.array_equal(again.points, scans[2].points)
    assert np.array_equal(again.label, scans[2].label) and np.array_equal(again.ring, scans[2].ring)
    other = Drive(seed=4, scans=4).scan(2)
    assert len(other.points) != len(scans[2].points) or not np.array_equal(other.points, scans[2].points)
    # a longer drive with the same seed starts exactly like the shorter one
    longer = Drive(seed=3, scans=9).scan(1)
    assert np.array_equal(longer.points, scans[1].points)


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_every_class_appears_in_a_short_drive(seed):
    names = get_labelset("nuscenes16").class_names
    d = Drive(seed=seed, scans=3)
    counts = np.zeros(256, np.int64)
    for scan in d.scans():
        counts += np.bincount(scan.label, minlength=256)
        # the only ignore (255) points are the ego car's own roof, as nuScenes labels vehicle.ego
        ego = scan.points[scan.label == 255]
        assert len(ego) > 100 and np.linalg.norm(ego[:, :3], axis=1).max() < 2.0
        assert np.allclose(ego[:, 2], -0.4, atol=0.1)
    missing = [names[i] for i in range(16) if counts[i] == 0]
    assert not missing, f"classes never hit: {missing}"
    assert counts[16:255].sum() == 0


def test_geometry_is_plausible(drive_scans):
    d, scans = drive_scans
    h = d.sensor.mount_height
    p = np.concatenate([s.points for s in scans])
    lab = np.concatenate([s.label for s in scans])
    z = p[:, 2]
    road = z[lab == DRIVEABLE]
    assert np.abs(np.median(road) + h) < 0.05 and np.percentile(np.abs(road + h), 90) < 0.2  # the body rocks
    walk = z[lab == SIDEWALK] + h
    assert 0.05 < np.median(walk) < 0.25  # raised by the curb
    assert np.median(z[lab == TERRAIN] + h) > -0.1
    assert np.percentile(z[lab == VEGETATION] + h, 90) > 3.0  # canopies
    assert np.percentile(z[lab == MANMADE] + h, 95) > 4.0  # buildings and poles
    ped = z[lab == PEDESTRIAN] + h
    assert ped.max() < 2.1 and np.median(ped) > 0.4
    assert (z[lab == CONE] + h).max() < 0.9
    assert np.median(z[lab == OTHER_FLAT] + h) < 0.3
    # lane markings: the brightest road points are far above the asphalt
    ri = p[lab == DRIVEABLE, 3]
    assert np.percentile(ri, 99.5) > 4 * np.median(ri)


def test_ego_moves_at_10_hz(drive_scans):
    d, scans = drive_scans
    stamps = np.array([s.stamp_ns for s in scans])
    assert np.all(np.diff(stamps) == 100_000_000)
    xs = np.array([s.sensor_pose[0, 3] for s in scans])
    step = np.diff(xs)
    assert np.allclose(step, d.speed * 0.1, rtol=0.05) and 0.2 < step.mean() < 1.3
    for s in scans:
        r = s.sensor_pose[:3, :3]
        assert np.allclose(r @ r.T, np.eye(3)) and abs(s.sensor_pose[2, 3] - d.sensor.mount_height) < 0.02
        assert 0.0 < np.degrees(np.arccos(r[2, 2])) < 1.0  # pitch and roll of a few tenths of a degree
