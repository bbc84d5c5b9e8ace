"""Sensor geometry read off one scan: elevation angles, and the beam count from them or from point order.

``info`` reports these figures and ``preset_advice`` picks a preset from them; both import them
from here.
"""

from __future__ import annotations

import math

import numpy as np


def elevation_deg(xyz: np.ndarray, min_range: float = 2.0) -> np.ndarray:
    """Elevation angle in degrees of the finite points farther than ``min_range`` (drops ego-vehicle hits)."""
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    horiz = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = np.hypot(horiz, xyz[:, 2]) > min_range
    return np.degrees(np.arctan2(xyz[keep, 2], horiz[keep]))


def estimate_beams(elev: np.ndarray, bin_deg: float = 0.05) -> int | None:
    """Number of distinct elevation rings: runs of populated 0.05-degree bins split by empty gaps."""
    if elev.size < 100:
        return None
    lo, hi = float(elev.min()), float(elev.max())
    if hi - lo < bin_deg:
        return 1
    hist, _ = np.histogram(elev, bins=max(int((hi - lo) / bin_deg), 1), range=(lo, hi))
    occupied = hist >= max(2, 0.05 * hist[hist > 0].mean())
    # a ring starts at an occupied bin preceded by at least two empty bins (or at the start)
    starts = (
        occupied
        & ~np.concatenate([[False], occupied[:-1]])
        & ~np.concatenate([[False, False], occupied[:-2]])
    )
    return int(starts.sum())


#: a step against the sweep direction up to this (radians) is jitter, not a jump to the next ring
_BACKTRACK_RAD = math.radians(30.0)


def beams_from_scan_order(xyz: np.ndarray, min_points_per_ring: int = 200) -> int | None:
    """Rings in a cloud stored laser by laser (KITTI ``.bin``): the azimuth turns the stored order sweeps.

    Each ring sweeps the full circle once, so the rings are the total azimuth swept, in turns. Steps
    are signed along the sweep direction: a small step back (a laser's offset, range noise near the
    -180/+180 deg cut) cancels the step forward it undoes instead of counting as a wrap-around, and a
    large step back (the next ring starting a little behind where the last ended) counts as nearly
    nothing. None when the cloud is not stored that way (azimuth-major or unordered).
    """
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if xyz.shape[0] < 1000:
        return None
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    step = np.remainder(np.diff(az) + math.pi, 2 * math.pi) - math.pi  # wrapped to [-pi, pi)
    along = step if np.median(step) >= 0 else -step
    forward = np.remainder(along + _BACKTRACK_RAD, 2 * math.pi) - _BACKTRACK_RAD
    rings = round(float(forward.sum()) / (2 * math.pi))
    if rings < 8 or xyz.shape[0] / rings < min_points_per_ring:
        return None  # azimuth-major order (nuScenes, most drivers) sweeps once; unordered points sweep wildly
    return rings
