"""Scan registration with the real KISS-ICP on simulated scans: the motion between scans is found."""

import numpy as np
import pytest

pytest.importorskip("kiss_icp")

from harpnext.fusion.registration import ScanOdometry
from pipeline.synth import Drive


def test_registration_follows_the_simulated_motion():
    drive = Drive(1, 12, "vlp16")
    odometry = ScanOdometry(max_range=80.0)
    scans = [drive.scan(k) for k in range(12)]
    poses = [odometry.pose(s.points[:, :3]) for s in scans]
    for a, b in ((8, 11), (9, 11)):
        est = np.linalg.inv(poses[a]) @ poses[b]
        true = np.linalg.inv(scans[a].sensor_pose) @ scans[b].sensor_pose
        assert np.linalg.norm(true[:3, 3]) > 0.5  # the ego moved
        assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 0.1
        assert np.abs(est[:3, :3] - true[:3, :3]).max() < 0.01


def test_a_scan_too_sparse_keeps_the_motion_model():
    odometry = ScanOdometry(max_range=80.0)
    first = odometry.pose(np.zeros((10, 3)))
    np.testing.assert_array_equal(first, np.eye(4))
