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


def beams_from_scan_order(xyz: np.ndarray, min_points_per_ring: int = 200) -> int | None:
    """Rings in a cloud stored laser by laser: one azimuth wrap-around (a jump over 180 degrees
    between consecutive points) ends each ring. None when the cloud is not stored that way."""
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if xyz.shape[0] < 1000:
        return None
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    wraps = int((np.abs(np.diff(az)) > math.pi).sum())
    rings = wraps + 1
    if rings < 8 or xyz.shape[0] / rings < min_points_per_ring:
        return None  # azimuth-major order (nuScenes, most drivers): one or a few wraps only
    return rings
