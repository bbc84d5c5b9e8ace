"""Procedural street generation: one straight street along +x with everything a city street holds.

Cross-section (y across the road, the ego drives toward +x in a right-hand lane, y < 0):
median or centre line | lanes | optional parking lane | curb + sidewalk | terrain verge | buildings,
fences, yards, parks. Side streets join at intersections. Along x, each side is cut into lots. Parked and
moving traffic fills the lanes; a "guaranteed" cluster just ahead of the start holds every rare class
(construction zone with cones and barriers, a bus, a semi-trailer rig, a truck, two-wheelers, pedestrians, a
traffic island), so even a drive of a few scans sees all 16 nuScenes classes.

Every loop along x draws from its own random stream, so a longer drive only extends the world of a
shorter one with the same seed. The steps live in ``layout`` (the cross-section and the stretches taken),
``markings`` (the ground's paint), ``roadside``, ``clusters`` and ``traffic``; :func:`generate_street` runs
them in order.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from pipeline.synth.clusters import guaranteed_clusters
from pipeline.synth.ground import Ground
from pipeline.synth.layout import SIDES, Occupancy, Rng, draw_layout
from pipeline.synth.markings import paint_ground
from pipeline.synth.roadside import roadside, side_street, sidewalks_and_median
from pipeline.synth.scene import Primitives, SceneBuilder
from pipeline.synth.traffic import parked, traffic


@dataclass(frozen=True)
class Street:
    """A generated world plus the ego route through it."""

    ground: Ground
    primitives: list[Primitives]
    ego_y: float  # lateral position of the ego lane centre
    ego_speed: float  # m/s along +x
    sidewalk_height: float

    @property
    def primitive_count(self) -> int:
        return sum(len(p) for p in self.primitives)


def generate_street(seed: int, length: float, ego_speed: float | None = None) -> Street:
    """Build a street for a drive of ``length`` metres starting at x = 0, deterministically from ``seed``."""

    def stream(*k: int) -> Rng:
        return np.random.default_rng([seed, 7031, *k])

    rng = stream(0)
    lay = draw_layout(rng, stream, length, ego_speed)
    b = SceneBuilder()
    occ = Occupancy()
    ground = paint_ground(lay, rng, stream(10))
    sidewalks_and_median(b, stream(1), occ, lay)
    guaranteed_clusters(b, stream(2), occ, lay)
    for i, (xc, half, walk, side) in enumerate(lay.crosses):
        side_street(b, stream(11, i), occ, lay, xc, half, walk, side)
    lots: list[list[float]] = []
    for si, s in SIDES:
        lots += roadside(b, functools.partial(stream, 3 + si), occ, lay, ground, s, si)
        if lay.parking:
            parked(b, stream(5 + si), occ, lay, s, si)
    traffic(b, functools.partial(stream, 7), occ, lay)
    ground = replace(ground, lots=np.array(lots, np.float64).reshape(-1, 4))
    return Street(
        ground=ground,
        primitives=b.build(),
        ego_y=lay.ego_y,
        ego_speed=lay.ego_speed,
        sidewalk_height=lay.sw_h,
    )
