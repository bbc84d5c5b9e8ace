"""Vehicles in the lanes: parked nose to tail in the parking lanes, moving at one speed per lane (so that
nobody runs into anybody), cyclists at the right edge of each direction."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.synth import objects as obj
from pipeline.synth.layout import SIDES, Layout, Occupancy, Rng, Streams
from pipeline.synth.scene import Frame, SceneBuilder

Make = Callable[[Frame, Rng], float]  # a vehicle builder (objects.car, objects.bus, ...); returns its length


def parked(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout, s: float, si: int) -> None:
    """Parked vehicles, nose to tail with gaps, in the parking lane of one side."""
    y = s * (lay.road_half - 1.1)
    yaw = 0.0 if s < 0 else np.pi
    x = lay.x_min
    while x < lay.x_max:
        r = rng.random()
        if r < 0.12:  # empty space
            x += float(rng.uniform(3, 10))
            continue
        length = {0: 4.8, 1: 7.5, 2: 2.2, 3: 11.0}[int(np.searchsorted([0.88, 0.95, 0.98], rng.random()))]
        if not occ.free(f"park{si}", x, x + length + 1):
            x += 2.0
            continue
        yy = y + rng.normal(0, 0.08)
        xc = x + length / 2
        if length == 4.8:
            got = obj.car(b.at(xc, yy, yaw + rng.normal(0, 0.02)), rng)
        elif length == 7.5:
            got = obj.truck(b.at(xc, yy, yaw), rng)
        elif length == 2.2:
            got = obj.motorcycle(b.at(xc, y - s * 0.4, yaw + 0.3), rng, rider=False)
        else:
            got = obj.semi_trailer(b.at(xc, yy, yaw), rng, with_tractor=False)
        occ.take(f"park{si}", x, x + got)
        x += got + float(rng.uniform(0.6, 2.0))


# A moving vehicle's kind by the draw r: below the first bound whose kind it is (else a motorcycle)
_LANE_VEHICLES: tuple[tuple[float, Make], ...] = (
    (0.78, obj.car),
    (0.86, obj.truck),
    (0.9, obj.bus),
    (0.93, obj.semi_trailer),
)


def _lane_vehicle(r: float) -> Make:
    """The builder of a moving vehicle for the draw ``r``."""
    return next((make for bound, make in _LANE_VEHICLES if r < bound), obj.motorcycle)


def traffic(b: SceneBuilder, streams: Streams, occ: Occupancy, lay: Layout) -> None:
    """Moving vehicles in every lane; one speed per lane so that nobody runs into anybody; cyclists near
    the right edge of each direction."""
    for si, s in SIDES:
        for k in range(lay.lanes):
            _lane_traffic(b, streams(10 * si + k), occ, lay, si, k)
        rng = streams(100 + si)
        for cx in np.arange(lay.x_min + rng.uniform(0, 60), lay.x_max, rng.uniform(60, 140)):
            v = -s * float(rng.uniform(3.5, 6.0))
            cyclist = b.at(
                float(cx), s * (lay.drive_half - 0.5), 0.0 if v > 0 else np.pi, velocity=(v, 0.0, 0.0)
            )
            obj.bicycle(cyclist, rng)


def _lane_traffic(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout, si: int, k: int) -> None:
    """Vehicles along lane ``k`` of side ``si`` at the lane's speed, kept clear of the ego."""
    y = lay.lane_y(si, k)
    own = si == 0 and k == lay.ego_lane
    vx = -(-1.0 if si == 0 else 1.0) * lay.lane_speed[si][k]  # right-hand traffic: y < 0 drives +x
    yaw = 0.0 if vx > 0 else np.pi
    x = lay.x_min + float(rng.uniform(0, 30))
    while x < lay.x_max:
        make = _lane_vehicle(rng.random())
        xc = x + 10.0  # centre guess; actual length is returned
        # keep clear of the ego in its own lane, and beside it during the first second elsewhere
        rel = xc + (vx - lay.ego_speed) * np.array([0.0, 0.5, 1.0])
        clash = (own and -16.0 < xc < 16.0) or (si == 0 and bool(np.any(np.abs(rel) < 14.0)))
        if clash or not occ.free(f"lane{si}{k}", xc - 10.0, xc + 10.0):
            x += 8.0
            continue
        yy = y + float(rng.normal(0, 0.15))
        length = make(b.at(xc, yy, yaw, velocity=(vx, 0.0, 0.0)), rng)
        x = xc + length / 2 + float(rng.uniform(6, 30))


def in_lane(
    b: SceneBuilder,
    rng: Rng,
    occ: Occupancy,
    lay: Layout,
    make: Make,
    x: float,
    si: int,
    k: int,
    length: float,
) -> None:
    """Place a vehicle in lane ``k`` of side ``si`` (0 right, 1 left), moving with that lane's speed."""
    vx = (1.0 if si == 0 else -1.0) * lay.lane_speed[si][k]
    occ.take(f"lane{si}{k}", x - length / 2 - 6, x + length / 2 + 6)
    make(b.at(x, lay.lane_y(si, k), 0.0 if vx > 0 else np.pi, velocity=(vx, 0.0, 0.0)), rng)
