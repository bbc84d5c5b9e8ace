"""VLS-128 azimuths timed as the ROS drivers time them (``--velodyne-timing ros-driver``).

A VLS-128 fires its 128 lasers in 16 groups of 8 over a 53.3 us firing sequence (four blocks of a
packet, one bank of 32 lasers each). velodyne-decoder turns each laser by its firing time in the
sequence, ``rate * (group + 2 * (laser // 64)) * 2.667 us`` (the timing VeloView uses, and the
physical one: lasers of neighbouring banks line up on the scene's edges with it). The ROS drivers
(nebula, ``velodyne_pointcloud``'s ``unpack_vls128``) step the azimuth by the difference to the next
block, and the four blocks of a sequence share one azimuth, so banks 1-3 (lasers 0-95) get no turn,
and the last bank is turned by ``rate * 53.3 us * 0.05 * (group + group // 8)`` except in a
packet's last sequence (no next block: no turn). Up to 0.12 deg at 10 Hz, 4 cm at 20 m.

:func:`ros_driver_timing` turns the library's points by the difference, so clouds compare with
those of a ROS stack point for point; the ranges, elevations and times stay the library's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: the models whose firing the re-timing describes
RETIMED_MODELS = ("VLS128", "AlphaPrime")
_GROUP_US = 2.666_667e-6  # seconds between two firing groups (53.333 us / 20 slots)
_SEQUENCES_PER_PACKET = 3  # 12 blocks, four a sequence
_MAX_STEP_S = 2e-4  # consecutive firings of a laser further apart than this are a gap, not a step


def ring_to_laser(calibration: Any) -> np.ndarray:
    """Laser id by ring, (lasers,) int64: the library's ring is the rank of the laser's vertical
    correction (stable), ``calibration`` the library's ``Calibration``."""
    import yaml

    lasers = yaml.safe_load(calibration.to_string())["lasers"]
    vert = np.array([float(entry["vert_correction"]) for entry in lasers])
    ids = np.array([int(entry["laser_id"]) for entry in lasers], dtype=np.int64)
    return ids[np.argsort(vert, kind="stable")]


def rotation_rate(xyz: np.ndarray, ring: np.ndarray, time: np.ndarray) -> float:
    """Degrees a second the head turns, from consecutive firings of each laser: their summed
    azimuth steps over their summed time steps (works on part of a rotation); 0 with no steps."""
    order = np.lexsort((time, ring))
    az = np.arctan2(xyz[order, 1].astype(np.float64), xyz[order, 0].astype(np.float64))
    t, r = time[order].astype(np.float64), ring[order]
    step = (np.pi - np.diff(az)) % (2 * np.pi) - np.pi  # clockwise, wrapped to (-pi, pi]
    dt = np.diff(t)
    ok = (r[1:] == r[:-1]) & (dt > 0) & (dt < _MAX_STEP_S)
    total = float(dt[ok].sum())
    return float(np.degrees(step[ok].sum()) / total) if total > 0 else 0.0


def ros_driver_timing(points: np.ndarray, lasers: np.ndarray) -> np.ndarray:
    """velodyne-decoder's (N, 8) VLS-128 points (x, y, z, intensity, time, column, ring, return)
    with x, y turned to the ROS drivers' azimuths; ``lasers`` from :func:`ring_to_laser`.

    The library's column counts firing sequences from the scan's first packet, so ``column % 3`` is
    the sequence's place in its packet.
    """
    if points.shape[0] == 0:
        return points
    ring = points[:, 6].astype(np.int64)
    rate = rotation_rate(points[:, :3], ring, points[:, 4])
    laser = lasers[ring]
    group = laser // 8
    library = rate * (group + 2 * (laser // 64)) * _GROUP_US
    turned = (laser >= 96) & (points[:, 5].astype(np.int64) % _SEQUENCES_PER_PACKET < 2)
    driver = np.where(turned, rate * (group + group // 8) * _GROUP_US, 0.0)
    turn = np.radians(driver - library)  # azimuth runs clockwise: x = r cos(az), y = -r sin(az)
    x, y = points[:, 0].astype(np.float64), points[:, 1].astype(np.float64)
    c, s = np.cos(turn), np.sin(turn)
    out = points.copy()
    out[:, 0] = x * c + y * s
    out[:, 1] = y * c - x * s
    return out
