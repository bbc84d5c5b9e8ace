"""What is painted on the ground: lane lines, zebra crossings with stop lines, side-street markings,
manhole covers and arrows; together with the terrain figures they make the street's :class:`Ground`."""

from __future__ import annotations

import numpy as np

from pipeline.synth.ground import Ground
from pipeline.synth.layout import Layout, Rng

_Line = tuple[float, float, float, float, float]  # y, half width, dash length (0 = solid), period, refl
_Patch = tuple[float, float, float, float, float]  # x0, x1, y0, y1, refl


def paint_ground(lay: Layout, rng: Rng, rc: Rng) -> Ground:
    """Painted lines, zebra crossings and the side-street corridors of the ground; the paint and the
    terrain come from ``rng``, where the crossings and manholes lie from ``rc``."""
    paint = float(rng.uniform(0.45, 0.7))
    centre_solid = bool(rng.random() < 0.5)
    ly, lh, ld, lp, lr = (np.array(column) for column in zip(*_lines(lay, paint, centre_solid), strict=True))
    crossings = [float(x) for x in np.arange(rc.uniform(25, 60), lay.x_max, rc.uniform(90, 160))]
    crossings += [xc - half - 3.5 for xc, half, _, _ in lay.crosses]
    patches = (
        _zebras(lay, crossings, paint)
        + _side_street_marks(lay, paint)
        + _manholes(lay, rc)
        + _arrows(lay, crossings, paint)
    )
    return Ground(
        road_half=lay.road_half,
        line_y=ly,
        line_half=lh,
        line_dash=ld,
        line_period=lp,
        line_refl=lr,
        patches=np.array(patches, np.float64).reshape(-1, 5),
        terrain_y=(lay.terrain_y(0), lay.terrain_y(1)),
        terrain_z=(lay.sw_h - 0.05, lay.sw_h - 0.05),
        terrain_slope=(float(rng.uniform(-0.01, 0.03)), float(rng.uniform(-0.01, 0.03))),
        terrain_refl=(float(rng.uniform(0.12, 0.25)), float(rng.uniform(0.12, 0.25))),
        asphalt_refl=float(rng.uniform(0.035, 0.07)),
        cross_x=np.array([c[0] for c in lay.crosses], np.float64),
        cross_half=np.array([c[1] for c in lay.crosses], np.float64),
        cross_walk=np.array([c[2] for c in lay.crosses], np.float64),
        cross_side=np.array([c[3] for c in lay.crosses], np.int64),
    )


def _lines(lay: Layout, paint: float, centre_solid: bool) -> list[_Line]:
    """Lines along the road: the centre line (without a median), lane dividers, edge and median lines."""
    m2 = lay.m2
    lines: list[_Line] = []
    if m2 == 0.0:
        if centre_solid:
            lines += [(0.12, 0.06, 0, 1, paint * 0.8), (-0.12, 0.06, 0, 1, paint * 0.8)]
        else:
            lines.append((0.0, 0.07, 3.0, 9.0, paint))
    for s in (-1.0, 1.0):
        lines += [(s * (m2 + k * lay.lane_w), 0.07, 3.0, 9.0, paint) for k in range(1, lay.lanes)]
        lines.append((s * (lay.drive_half - 0.15), 0.08, 0, 1, paint))
        if m2 > 0:
            lines.append((s * (m2 + 0.2), 0.07, 0, 1, paint))
    return lines


def _zebras(lay: Layout, crossings: list[float], paint: float) -> list[_Patch]:
    """A zebra crossing at each x of ``crossings`` (not on the median), with a stop line on each side."""
    m2, drive_half = lay.m2, lay.drive_half
    patches: list[_Patch] = []
    for xc in crossings:
        for yy in np.arange(-drive_half + 0.4, drive_half - 0.4, 1.0):
            if m2 > 0 and abs(yy + 0.25) < m2:
                continue
            patches.append((xc - 2.0, xc + 2.0, yy, yy + 0.5, paint))
        patches.append((xc - 3.0, xc - 2.6, -drive_half, -m2, paint))  # stop lines
        patches.append((xc + 2.6, xc + 3.0, m2, drive_half, paint))
    return patches


def _side_street_marks(lay: Layout, paint: float) -> list[_Patch]:
    """Side streets: a dashed centre line and a stop line at the mouth."""
    patches: list[_Patch] = []
    for xc, half, _, side in lay.crosses:
        for s in (-1.0, 1.0) if side == 0 else (float(side),):
            y_mouth = s * (lay.road_half + 1.5)
            for y0 in np.arange(lay.road_half + 3.0, lay.road_half + 70.0, 9.0):
                ya, yb = s * y0, s * (y0 + 3)
                patches.append((xc - 0.07, xc + 0.07, min(ya, yb), max(ya, yb), paint))
            # the lane that drives toward the main road
            x_lane = (xc - half, xc) if s > 0 else (xc, xc + half)
            ya, yb = y_mouth, y_mouth + s * 0.4
            patches.append((x_lane[0], x_lane[1], min(ya, yb), max(ya, yb), paint))
    return patches


def _manholes(lay: Layout, rc: Rng) -> list[_Patch]:
    """Manhole covers every 15-40 m, somewhere across the driving lanes."""
    patches: list[_Patch] = []
    for xm in np.arange(lay.x_min + rc.uniform(0, 30), lay.x_max, rc.uniform(15, 40)):
        ym = float(rc.uniform(-lay.drive_half + 0.8, lay.drive_half - 0.8))
        patches.append((xm - 0.35, xm + 0.35, ym - 0.35, ym + 0.35, float(rc.uniform(0.1, 0.2))))
    return patches


def _arrows(lay: Layout, crossings: list[float], paint: float) -> list[_Patch]:
    """Straight-ahead arrows before each crossing, in every lane of both directions."""
    patches: list[_Patch] = []
    for xc in crossings:
        for s in (-1.0, 1.0):
            for k in range(lay.lanes):
                yc = lay.lane_y(0 if s < 0 else 1, k)
                xa = xc + s * 12.0  # upstream of the crossing for that direction
                patches.append((xa - 2.5, xa + 2.5, yc - 0.1, yc + 0.1, paint))
                patches.append((xa - s * 3.3 - 0.6, xa - s * 3.3 + 0.6, yc - 0.4, yc + 0.4, paint))
    return patches
