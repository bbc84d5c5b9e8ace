"""Along the road: sidewalks and the median, side streets, and on each side the street furniture, the
pedestrians walking and the lots behind the verge (buildings, yards, parks, open land, car parks)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.synth import objects as obj
from pipeline.synth.classes import OTHER_FLAT, SIDEWALK
from pipeline.synth.ground import Ground
from pipeline.synth.layout import SIDES, Layout, Occupancy, Rng, Streams, pieces, sidewalk_cuts
from pipeline.synth.scene import SceneBuilder


def sidewalks_and_median(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout) -> None:
    """Sidewalks (their road-side faces are the curbs), cut where side streets join, and the median."""
    for si, s in SIDES:
        yc = s * (lay.road_half + lay.sw_w[si] / 2)
        refl = float(rng.uniform(0.14, 0.26))
        for a, e in pieces(lay.x_min, lay.x_max, sidewalk_cuts(lay, si)):
            b.span_x(a, e, yc, lay.sw_h / 2, lay.sw_w[si] / 2, lay.sw_h / 2, SIDEWALK, refl)
        for a, e in sidewalk_cuts(lay, si, pad=6.0):
            occ.take(f"park{si}", a, e)
            occ.take(f"side{si}", a + 5.0, e - 5.0)
    both = [(xc - h - 3, xc + h + 3) for xc, h, _, _ in lay.crosses]
    if lay.m2 > 0:
        _median(b, rng, lay, both)
    else:  # traffic islands (pedestrian refuges) here and there along the centre line
        for ix in np.arange(lay.x_min + rng.uniform(0, 80), lay.x_max, rng.uniform(70, 130)):
            if all(ix + 7 < a or ix - 7 > e for a, e in both):
                island(b, rng, float(ix), lay.sw_h)


def _median(b: SceneBuilder, rng: Rng, lay: Layout, cuts: list[tuple[float, float]]) -> None:
    """The raised median (other_flat) in 20-60 m pieces with gaps, half of them planted."""
    x = lay.x_min
    while x < lay.x_max:
        seg = float(rng.uniform(20, 60))
        plant = rng.random() < 0.5
        for a, e in pieces(x, x + seg, cuts, step=1e9):
            b.span_x(
                a, e, 0.0, lay.sw_h / 2, lay.m2, lay.sw_h / 2, OTHER_FLAT, float(rng.uniform(0.12, 0.25))
            )
            if not plant:
                continue
            for tx in np.arange(a + 4, e - 2, 10.0):
                if lay.m2 > 0.9:
                    obj.tree(b, rng, float(tx), 0.0, lay.sw_h, 0.8)
                else:
                    obj.bush(b, rng, float(tx), 0.0, lay.sw_h)
        x += seg + float(rng.uniform(6, 14))


def island(b: SceneBuilder, rng: Rng, x: float, sw_h: float) -> None:
    """A narrow raised traffic island on the centre line (other_flat) with a keep-right sign and a bollard."""
    half = float(rng.uniform(3.0, 6.0))
    b.box((x, 0.0, sw_h / 2), (half, 0.45, sw_h / 2), 0.0, OTHER_FLAT, float(rng.uniform(0.15, 0.3)))
    obj.sign_post(b, rng, x + half - 0.4, 0.0, 0.0)
    obj.bollard(b, x - half + 0.4, 0.0)


def side_street(
    b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout, xc: float, half: float, walk: float, side: int
) -> None:
    """A side street joining at x = ``xc``: its sidewalks, corner furniture, buildings, and cars waiting at
    the mouth."""
    for s in (-1.0, 1.0) if side == 0 else (float(side),):
        si = 0 if s < 0 else 1
        occ.take(f"verge{si}", xc - half - walk - 1.0, xc + half + walk + 1.0)
        refl = float(rng.uniform(0.14, 0.26))
        y0 = lay.road_half
        for ya in np.arange(y0, y0 + 70.0, 10.0):
            for sx in (-1.0, 1.0):
                center = (xc + sx * (half + walk / 2), s * (ya + 5.0), lay.sw_h / 2)
                b.box(center, (walk / 2, 5.0, lay.sw_h / 2), 0.0, SIDEWALK, refl)
        for sx in (-1.0, 1.0):  # corner traffic lights and a few trees along the side street
            obj.traffic_light(b, rng, xc + sx * (half + 0.4), s * (y0 + 0.6), -s)
            for ty in np.arange(y0 + rng.uniform(6, 10), y0 + 60.0, rng.uniform(8, 14)):
                if walk > 2.0 and rng.random() < 0.6:
                    obj.tree(b, rng, xc + sx * (half + walk - 0.8), s * float(ty), lay.sw_h)
                elif rng.random() < 0.3:
                    obj.street_light(b, rng, xc + sx * (half + 0.4), s * float(ty), 0.0)
        _side_street_blocks(b, rng, lay, xc, half + walk, s, si)
        _side_street_cars(b, rng, lay, xc, half, s)


def _side_street_blocks(
    b: SceneBuilder, rng: Rng, lay: Layout, xc: float, edge: float, s: float, si: int
) -> None:
    """Buildings along a side street beyond the main street's lots, facades facing the side street;
    ``edge`` = how far the side street's sidewalks reach from its centre line."""
    for sx in (-1.0, 1.0):
        for ya in np.arange(
            lay.terrain_y(si) + lay.verge[si] + 24.0, lay.road_half + 70.0, rng.uniform(14, 24)
        ):
            if rng.random() < 0.6:
                depth, length = float(rng.uniform(8, 14)), float(rng.uniform(8, 13))
                bx = xc + sx * (edge + rng.uniform(1.0, 4.0) + depth / 2)
                obj.block(b, rng, bx, s * float(ya), depth / 2, length / 2)


def _side_street_cars(b: SceneBuilder, rng: Rng, lay: Layout, xc: float, half: float, s: float) -> None:
    """Cars waiting at a side street's stop line, facing the main road; parked cars further up."""
    x_lane = xc - s * half / 2
    if rng.random() < 0.7:
        yy = s * (lay.road_half + 2.0)
        for _ in range(int(rng.integers(1, 3))):
            length = obj.car(b.at(x_lane, yy + s * 2.4, -s * np.pi / 2), rng)
            yy += s * (length + rng.uniform(1.0, 2.5))
    for ty in np.arange(lay.road_half + 15.0, lay.road_half + 60.0, rng.uniform(6, 12)):
        if half > 5.0 and rng.random() < 0.6:
            obj.car(b.at(xc + s * (half - 1.1), s * float(ty), s * np.pi / 2), rng)


@dataclass(frozen=True)
class _Side:
    """One side of the main street being furnished."""

    b: SceneBuilder
    occ: Occupancy
    lay: Layout
    s: float  # -1 right of the road (y < 0), +1 left
    si: int  # 0 right, 1 left

    @property
    def sw_w(self) -> float:
        return self.lay.sw_w[self.si]

    @property
    def terrain_y(self) -> float:
        return self.lay.terrain_y(self.si)

    @property
    def verge(self) -> float:
        return self.lay.verge[self.si]

    @property
    def front(self) -> float:
        """Where the lots begin, beyond the verge."""
        return self.terrain_y + self.verge


def roadside(
    b: SceneBuilder, streams: Streams, occ: Occupancy, lay: Layout, ground: Ground, s: float, si: int
) -> list[list[float]]:
    """Street furniture on one sidewalk, then lots (buildings, yards, parks, car parks) behind the verge.

    ``streams(k)`` gives the random stream of loop k. Returns the paved car parks as [x0, x1, y0, y1]."""
    side = _Side(b, occ, lay, s, si)
    _furniture(side, streams(0))
    _walkers(side, streams(1))
    return _lots(side, streams(2), ground)


def _furniture(side: _Side, rng: Rng) -> None:
    """Street lights every 22-38 m with trees, signs, bins and the like between them."""
    lay, si = side.lay, side.si
    cuts = sidewalk_cuts(lay, si, pad=1.0)

    def on_walk(x0: float, x1: float) -> bool:
        return side.occ.free(f"side{si}", x0, x1) and all(x1 < a or x0 > e for a, e in cuts)

    curb_y = side.s * (lay.road_half + 0.45)
    x = lay.x_min + float(rng.uniform(0, 20))
    while x < lay.x_max:
        if on_walk(x - 1, x + 1):
            obj.street_light(side.b, rng, x, curb_y, -side.s)
        gap = float(rng.uniform(22, 38))
        for tx in np.arange(x + rng.uniform(3, 6), x + gap - 3, rng.uniform(6, 12)):
            if on_walk(tx - 1.5, tx + 1.5):
                _furniture_piece(side, rng, float(tx), curb_y)
        x += gap


def _furniture_piece(side: _Side, rng: Rng, tx: float, curb_y: float) -> None:
    """One piece of street furniture at x = ``tx`` (or nothing), drawn by its share of sidewalks."""
    b, s, sw_h = side.b, side.s, side.lay.sw_h
    r = rng.random()
    if r < 0.45 and side.sw_w > 2.2:
        obj.tree(b, rng, tx, s * (side.lay.road_half + 1.0), sw_h)
    elif r < 0.6:
        obj.sign_post(b, rng, tx, curb_y, 0.0)
    elif r < 0.7:
        obj.bin_or_box(b, rng, tx, s * (side.terrain_y - 0.5), sw_h)
    elif r < 0.78:
        obj.traffic_light(b, rng, tx, curb_y, -s)
    elif r < 0.85:
        for k in range(3):
            obj.bollard(b, tx + 1.2 * k, curb_y)
    elif r < 0.9:
        obj.hydrant(b, rng, tx, curb_y, sw_h)
    elif r < 0.95 and side.sw_w > 2.5:
        obj.planter(b, rng, tx, s * (side.terrain_y - 0.6), sw_h)


def _walkers(side: _Side, rng: Rng) -> None:
    """Pedestrians walking along the sidewalk (they cross side streets at the corners)."""
    lay, s = side.lay, side.s
    for px in np.arange(lay.x_min + rng.uniform(0, 30), lay.x_max, rng.uniform(12, 35)):
        v = float(rng.choice([1.0, -1.0]) * rng.uniform(0.9, 1.6))
        py = s * (lay.road_half + side.sw_w * float(rng.uniform(0.35, 0.85)))
        obj.pedestrian(side.b.at(float(px), py, 0.0 if v > 0 else np.pi, lay.sw_h, (v, 0.0, 0.0)), rng)


def _lots(side: _Side, rng: Rng, ground: Ground) -> list[list[float]]:
    """Lots of 10-35 m along the side, each a building, a yard, a park, open land or a car park; returns
    the car parks as [x0, x1, y0, y1]."""
    lay = side.lay
    car_parks: list[list[float]] = []
    x = lay.x_min
    while x < lay.x_max:
        lot = float(rng.uniform(10, 35))
        kind = str(
            rng.choice(["building", "yard", "park", "open", "parking"], p=[0.5, 0.2, 0.14, 0.08, 0.08])
        )
        if not side.occ.free(f"verge{side.si}", x, x + lot):
            x += 3.0  # works, a side street or other placed objects here
            continue
        if kind == "parking":
            car_parks.append(_car_park(side, rng, ground, x, lot))
        else:
            _LOTS[kind](side, rng, x, lot)
        x += lot
    return car_parks


def _building_lot(side: _Side, rng: Rng, x: float, lot: float) -> None:
    """A building facing the road, a few metres of gap to the next lot."""
    x1 = x + lot - float(rng.uniform(0.5, 4.0))
    obj.building(side.b, rng, x + 0.5, x1, side.s * side.front, side.s, float(rng.uniform(8, 20)))


def _yard(side: _Side, rng: Rng, x: float, lot: float) -> None:
    """A fenced yard with trees and bushes, often a house at the back."""
    b, s, front, z = side.b, side.s, side.front, side.lay.sw_h - 0.05
    obj.fence(b, rng, x + 0.5, x + lot - 0.5, s * (front + 0.3), z)
    for tx in np.arange(x + 2, x + lot - 2, rng.uniform(4, 9)):
        grow: Callable[[SceneBuilder, Rng, float, float, float], None] = (
            obj.tree if rng.random() < 0.5 else obj.bush
        )
        grow(b, rng, float(tx), s * (front + rng.uniform(2, 6)), z)
    if rng.random() < 0.6:
        obj.building(b, rng, x + 2, x + lot - 2, s * (front + 9.0), s, float(rng.uniform(8, 14)))


def _park(side: _Side, rng: Rng, x: float, lot: float) -> None:
    """Trees, sometimes behind a hedge."""
    b, s, front, z = side.b, side.s, side.front, side.lay.sw_h - 0.05
    if rng.random() < 0.5:
        obj.hedge(b, rng, x + 0.5, x + lot - 0.5, s * (front + 0.6), z)
    for _ in range(int(rng.integers(2, 7))):
        tx = float(x + rng.uniform(1, lot - 1))
        obj.tree(b, rng, tx, s * (front + rng.uniform(2, 18)), z, scale=1.2)


def _open_lot(side: _Side, rng: Rng, x: float, lot: float) -> None:
    """Open land: bushes on a wide verge, maybe a fence further back."""
    b, s, z = side.b, side.s, side.lay.sw_h - 0.05
    if side.verge > 1.5 and rng.random() < 0.5:
        for tx in np.arange(x + 2, x + lot - 2, rng.uniform(3, 8)):
            obj.bush(b, rng, float(tx), s * (side.terrain_y + side.verge / 2), z)
    if rng.random() < 0.5:
        obj.fence(b, rng, x + 0.5, x + lot - 0.5, s * (side.front + rng.uniform(3, 12)), z)


_LOTS: dict[str, Callable[[_Side, Rng, float, float], None]] = {
    "building": _building_lot,
    "yard": _yard,
    "park": _park,
    "open": _open_lot,
}


def _car_park(side: _Side, rng: Rng, ground: Ground, x: float, lot: float) -> list[float]:
    """A paved lot with cars parked nose-in, and a low hedge at the back; returns its [x0, x1, y0, y1]."""
    b, s, front = side.b, side.s, side.front
    depth = float(rng.uniform(12, 18))
    ya, yb = side.terrain_y, front + depth
    for px in np.arange(x + 1.5, x + lot - 1.5, 2.6):
        if rng.random() < 0.7:
            yy = s * (front + 3.0)
            yaw = s * np.pi / 2 + (np.pi if rng.random() < 0.3 else 0.0)
            obj.car(b.at(float(px), yy, yaw, ground.terrain_height(yy)), rng)
    if rng.random() < 0.6:
        obj.hedge(b, rng, x + 0.5, x + lot - 0.5, s * (yb + 0.5), ground.terrain_height(s * yb))
    return [x, x + lot, min(s * ya, s * yb), max(s * ya, s * yb)]
