"""Procedural street generation: one straight street along +x with everything a city street holds.

Cross-section (y across the road, the ego drives toward +x in a right-hand lane, y < 0):
median or centre line | lanes | optional parking lane | curb + sidewalk | terrain verge | buildings,
fences, yards, parks. Side streets join at intersections. Along x, each side is cut into lots. Parked and
moving traffic fills the lanes; a "guaranteed" cluster just ahead of the start holds every rare class
(construction zone with cones and barriers, a bus, a semi-trailer rig, a truck, two-wheelers, pedestrians, a
traffic island), so even a drive of a few scans sees all 16 nuScenes classes.

Every loop along x draws from its own random stream, so a longer drive only extends the world of a
shorter one with the same seed.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from pipeline.synth import objects as obj
from pipeline.synth.classes import OTHER_FLAT, SIDEWALK
from pipeline.synth.ground import Ground
from pipeline.synth.scene import Frame, Primitives, SceneBuilder

Rng = np.random.Generator
Streams = Callable[[int], Rng]  # loop index -> that loop's random stream
Make = Callable[[Frame, Rng], float]  # a vehicle builder (objects.car, objects.bus, ...)
SideStreet = tuple[float, float, float, int]  # x, half width, sidewalk width, side (-1, +1, 0 = both)
SIDES = ((0, -1.0), (1, 1.0))  # side index and sign: 0 right of the road (y < 0), 1 left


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


@dataclass(frozen=True)
class _Layout:
    """The street's cross-section and the places reserved along it."""

    lanes: int  # per direction
    lane_w: float
    m2: float  # half median width (0 = painted centre line)
    parking: bool
    drive_half: float  # outer edge of the driving lanes
    road_half: float  # curb line
    sw_h: float  # sidewalk (curb) height
    sw_w: tuple[float, float]  # sidewalk widths, right (y < 0) and left side
    verge: tuple[float, float]  # terrain strip between sidewalk and lots
    ego_lane: int
    lane_speed: tuple[tuple[float, ...], ...]  # per side, per lane, m/s
    crosses: tuple[SideStreet, ...]  # side streets
    clusters: tuple[float, ...]  # where the clusters of rare classes start
    x_min: float
    x_max: float

    def terrain_y(self, si: int) -> float:
        return self.road_half + self.sw_w[si]

    def lane_y(self, si: int, k: int) -> float:
        return (-1.0 if si == 0 else 1.0) * (self.m2 + (k + 0.5) * self.lane_w)

    @property
    def ego_y(self) -> float:
        return self.lane_y(0, self.ego_lane)

    @property
    def ego_speed(self) -> float:
        return self.lane_speed[0][self.ego_lane]


class _Occupancy:
    """Intervals along x already taken in a named strip (a lane, a parking lane, a sidewalk band)."""

    def __init__(self) -> None:
        self._taken: dict[str, list[tuple[float, float]]] = {}

    def free(self, strip: str, x0: float, x1: float) -> bool:
        return all(x1 <= a or x0 >= b for a, b in self._taken.get(strip, []))

    def take(self, strip: str, x0: float, x1: float) -> None:
        self._taken.setdefault(strip, []).append((x0, x1))


def generate_street(seed: int, length: float, ego_speed: float | None = None) -> Street:
    """Build a street for a drive of ``length`` metres starting at x = 0, deterministically from ``seed``."""

    def stream(*k: int) -> Rng:
        return np.random.default_rng([seed, 7031, *k])

    rng = stream(0)
    lay = _layout(rng, stream, length, ego_speed)
    b = SceneBuilder()
    occ = _Occupancy()
    ground = _ground(lay, rng, stream(10))
    _sidewalks_and_median(b, stream(1), occ, lay)
    _guaranteed(b, stream(2), occ, lay)
    for i, (xc, half, walk, side) in enumerate(lay.crosses):
        _side_street(b, stream(11, i), occ, lay, xc, half, walk, side)
    lots: list[list[float]] = []
    for si, s in SIDES:
        lots += _roadside(b, functools.partial(stream, 3 + si), occ, lay, ground, s, si)
        if lay.parking:
            _parked(b, stream(5 + si), occ, lay, s, si)
    _traffic(b, functools.partial(stream, 7), occ, lay)
    ground = replace(ground, lots=np.array(lots, np.float64).reshape(-1, 4))
    return Street(
        ground=ground,
        primitives=b.build(),
        ego_y=lay.ego_y,
        ego_speed=lay.ego_speed,
        sidewalk_height=lay.sw_h,
    )


def _layout(rng: Rng, stream: Callable[..., Rng], length: float, ego_speed: float | None) -> _Layout:
    """The cross-section drawn from ``rng``, the cluster starts and the side streets (own streams)."""
    x_min, x_max = -170.0, length + 170.0
    lanes = int(rng.choice([1, 2, 3], p=[0.5, 0.4, 0.1]))
    lane_w = float(rng.uniform(3.1, 3.6))
    median_w = float(rng.uniform(1.4, 3.0)) if (lanes >= 2 and rng.random() < 0.6) else 0.0
    parking = bool(rng.random() < 0.7)
    m2 = median_w / 2
    drive_half = m2 + lanes * lane_w
    sw_h = float(rng.uniform(0.12, 0.18))
    sw_w = (float(rng.uniform(1.8, 4.0)), float(rng.uniform(1.8, 4.0)))

    def verge_width() -> float:
        return float(rng.choice([0.0, rng.uniform(1.0, 3.0), rng.uniform(3.0, 7.0)], p=[0.3, 0.4, 0.3]))

    verge = (verge_width(), verge_width())
    ego_lane = lanes - 1 if rng.random() < 0.6 else int(rng.integers(lanes))  # lane 0 = innermost
    ego_speed = float(ego_speed if ego_speed is not None else rng.uniform(5.0, 10.0))
    speeds = tuple(
        tuple(
            ego_speed if (si == 0 and k == ego_lane) else float(rng.uniform(5.0, 13.0)) for k in range(lanes)
        )
        for si in range(2)
    )
    clusters = _cluster_starts(stream(9), length)
    return _Layout(
        lanes=lanes,
        lane_w=lane_w,
        m2=m2,
        parking=parking,
        drive_half=drive_half,
        road_half=drive_half + (2.3 if parking else 0.0),
        sw_h=sw_h,
        sw_w=sw_w,
        verge=verge,
        ego_lane=ego_lane,
        lane_speed=speeds,
        crosses=_side_streets(stream(8), clusters, x_min, x_max),
        clusters=clusters,
        x_min=x_min,
        x_max=x_max,
    )


def _cluster_starts(rs: Rng, length: float) -> tuple[float, ...]:
    """The first cluster a few metres ahead of the start, then one every 140 m of the drive."""
    return (float(rs.uniform(5.0, 9.0)), *(float(x) for x in np.arange(140.0, length + 40.0, 140.0)))


def _side_streets(rs: Rng, starts: tuple[float, ...], x_min: float, x_max: float) -> tuple[SideStreet, ...]:
    """Side streets every 60-150 m, kept out of the clusters."""
    crosses = []
    x = x_min + float(rs.uniform(0, 60))
    while x < x_max:
        half = float(rs.choice([3.0, rs.uniform(3.2, 3.6), rs.uniform(5.5, 7.0)], p=[0.2, 0.5, 0.3]))
        walk = float(rs.uniform(1.5, 3.0))
        side = int(rs.choice([-1, 1, 0], p=[0.3, 0.3, 0.4]))
        if all(x + half + walk + 8 < x0 - 10 or x - half - walk - 8 > x0 + 60 for x0 in starts):
            crosses.append((x, half, walk, side))
        x += float(rs.uniform(60, 150))
    return tuple(crosses)


# --- the ground: painted lines and patches --------------------------------------------------------

_Line = tuple[float, float, float, float, float]  # y, half width, dash length (0 = solid), period, refl
_Patch = tuple[float, float, float, float, float]  # x0, x1, y0, y1, refl


def _ground(lay: _Layout, rng: Rng, rc: Rng) -> Ground:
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


def _lines(lay: _Layout, paint: float, centre_solid: bool) -> list[_Line]:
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


def _zebras(lay: _Layout, crossings: list[float], paint: float) -> list[_Patch]:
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


def _side_street_marks(lay: _Layout, paint: float) -> list[_Patch]:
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


def _manholes(lay: _Layout, rc: Rng) -> list[_Patch]:
    """Manhole covers every 15-40 m, somewhere across the driving lanes."""
    patches: list[_Patch] = []
    for xm in np.arange(lay.x_min + rc.uniform(0, 30), lay.x_max, rc.uniform(15, 40)):
        ym = float(rc.uniform(-lay.drive_half + 0.8, lay.drive_half - 0.8))
        patches.append((xm - 0.35, xm + 0.35, ym - 0.35, ym + 0.35, float(rc.uniform(0.1, 0.2))))
    return patches


def _arrows(lay: _Layout, crossings: list[float], paint: float) -> list[_Patch]:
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


# --- sidewalks, the median, side streets ----------------------------------------------------------


def _cuts(lay: _Layout, si: int, pad: float = 0.0) -> list[tuple[float, float]]:
    """x intervals where a side street crosses the sidewalk of side ``si``."""
    s = -1 if si == 0 else 1
    return [(xc - half - pad, xc + half + pad) for xc, half, _, side in lay.crosses if side in (0, s)]


def _segments(
    x0: float, x1: float, cuts: list[tuple[float, float]], step: float = 10.0
) -> list[tuple[float, float]]:
    """Pieces of at most ``step`` metres covering [x0, x1] minus the ``cuts``."""
    edges = sorted(cuts)
    out, x = [], x0
    for a, b in [*edges, (x1, x1)]:
        while x < min(a, x1) - 1e-6:
            e = min(x + step, a, x1)
            out.append((x, e))
            x = e
        x = max(x, b)
    return out


def _sidewalks_and_median(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout) -> None:
    """Sidewalks (their road-side faces are the curbs), cut where side streets join, and the median."""
    for si, s in SIDES:
        yc = s * (lay.road_half + lay.sw_w[si] / 2)
        refl = float(rng.uniform(0.14, 0.26))
        for a, e in _segments(lay.x_min, lay.x_max, _cuts(lay, si)):
            b.span_x(a, e, yc, lay.sw_h / 2, lay.sw_w[si] / 2, lay.sw_h / 2, SIDEWALK, refl)
        for a, e in _cuts(lay, si, pad=6.0):
            occ.take(f"park{si}", a, e)
            occ.take(f"side{si}", a + 5.0, e - 5.0)
    both = [(xc - h - 3, xc + h + 3) for xc, h, _, _ in lay.crosses]
    if lay.m2 > 0:
        _median(b, rng, lay, both)
    else:  # traffic islands (pedestrian refuges) here and there along the centre line
        for ix in np.arange(lay.x_min + rng.uniform(0, 80), lay.x_max, rng.uniform(70, 130)):
            if all(ix + 7 < a or ix - 7 > e for a, e in both):
                _island(b, rng, float(ix), lay.sw_h)


def _median(b: SceneBuilder, rng: Rng, lay: _Layout, cuts: list[tuple[float, float]]) -> None:
    """The raised median (other_flat) in 20-60 m pieces with gaps, half of them planted."""
    x = lay.x_min
    while x < lay.x_max:
        seg = float(rng.uniform(20, 60))
        plant = rng.random() < 0.5
        for a, e in _segments(x, x + seg, cuts, step=1e9):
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


def _island(b: SceneBuilder, rng: Rng, x: float, sw_h: float) -> None:
    """A narrow raised traffic island on the centre line (other_flat) with a keep-right sign and a bollard."""
    half = float(rng.uniform(3.0, 6.0))
    b.box((x, 0.0, sw_h / 2), (half, 0.45, sw_h / 2), 0.0, OTHER_FLAT, float(rng.uniform(0.15, 0.3)))
    obj.sign_post(b, rng, x + half - 0.4, 0.0, 0.0)
    obj.bollard(b, x - half + 0.4, 0.0)


def _side_street(
    b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout, xc: float, half: float, walk: float, side: int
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
    b: SceneBuilder, rng: Rng, lay: _Layout, xc: float, edge: float, s: float, si: int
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


def _side_street_cars(b: SceneBuilder, rng: Rng, lay: _Layout, xc: float, half: float, s: float) -> None:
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


# --- the cluster of rare classes ------------------------------------------------------------------


def _guaranteed(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout) -> None:
    """The cluster of rare classes just ahead of the start (and, on long drives, again further on).

    Along x from the cluster start x0, right (ego) side: parked two-wheelers, a construction zone, a bus
    stop, with the parking lane kept clear so that parked cars do not hide them; left side: a parked
    semi-trailer rig and a truck (or, without parking lanes, the same moving in the far lanes).
    """
    for x0 in lay.clusters:
        occ.take("park0", x0 - 8, x0 + 45)
        occ.take("side0", x0 - 1, x0 + 25)
        occ.take("verge0", x0 + 4, x0 + 25)
        _parked_two_wheelers(b, rng, lay, x0)
        _construction_zone(b, rng, lay, x0)
        _bus_stop(b, rng, occ, lay, x0)
        _rig_and_truck(b, rng, occ, lay, x0)
        # other_flat: a low lane delimiter beside the parking lane, or a traffic island on the centre line
        if lay.parking:
            dl = float(rng.uniform(6.0, 12.0))
            center = (x0 - 6.0 + dl / 2, -(lay.drive_half + 0.05), 0.05)
            b.box(center, (dl / 2, 0.12, 0.05), 0.0, OTHER_FLAT, 0.3)
        if lay.m2 == 0.0:
            _island(b, rng, x0 + 8.0, lay.sw_h)
        # two-wheelers riding: a cyclist at the right road edge, a motorcycle and a car coming the other way
        cyclist = b.at(x0 + 14.0, -(lay.drive_half - 0.5), 0.0, velocity=(lay.ego_speed * 0.5, 0.0, 0.0))
        obj.bicycle(cyclist, rng)
        _in_lane(b, rng, occ, lay, obj.motorcycle, x0 + 13.0, 1, 0, 2.5)
        _in_lane(b, rng, occ, lay, obj.car, x0 + 2.0, 1, 0, 5.0)
        _cluster_pedestrians(b, rng, lay, x0)


def _parked_two_wheelers(b: SceneBuilder, rng: Rng, lay: _Layout, x0: float) -> None:
    """Parked bicycles and a motorcycle on the right sidewalk (the motorcycle in the parking lane)."""
    road_half, sw_h = lay.road_half, lay.sw_h
    ys = -(road_half + min(lay.sw_w[0] * 0.6, 1.4))
    for k in range(int(rng.integers(2, 5))):
        obj.bicycle(b.at(x0 + 0.8 * k, ys, np.pi / 2 + rng.normal(0, 0.05), z=sw_h), rng, rider=False)
    y_moto = -(road_half - 0.9) if lay.parking else ys
    obj.motorcycle(b.at(x0 + 4.0, y_moto, 0.3, z=0.0 if lay.parking else sw_h), rng, rider=False)


def _construction_zone(b: SceneBuilder, rng: Rng, lay: _Layout, x0: float) -> None:
    """Cones along the edge, barriers, a machine behind them: in the parking lane (closed, with the
    sidewalk behind it) or, without one, on the verge with the cones along the curb."""
    zx, zone_len, sw_h = x0 + 8.0, 15.0, lay.sw_h
    if lay.parking:
        y_cones, z_cones = lay.drive_half + 0.35, 0.0
        y_barrier, z_barrier = lay.drive_half + 1.1, 0.0
        y_machine = lay.road_half + 2.0
    else:
        y_cones, z_cones = lay.road_half + 0.3, sw_h
        y_barrier, z_barrier = lay.terrain_y(0) + 0.6, sw_h - 0.05
        y_machine = lay.terrain_y(0) + 3.2
    for cx in np.arange(zx, zx + zone_len, 2.5):
        cone_x = float(cx + rng.normal(0, 0.1))
        obj.traffic_cone(b, rng, cone_x, -float(y_cones + rng.normal(0, 0.05)), z_cones)
    bx = zx + 1.0
    while bx < zx + zone_len - 2:
        bx += obj.barrier(b, rng, bx + 1.0, -y_barrier, 0.0, z=z_barrier) + 0.15
    machine = b.at(zx + zone_len / 2, -y_machine, float(rng.choice([0.0, np.pi])), z=sw_h)
    obj.construction_vehicle(machine, rng)


def _bus_stop(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout, x0: float) -> None:
    """A bus at a stop on the right (with a shelter where the sidewalk is wide enough), or, without a
    parking lane, a bus passing the other way."""
    road_half, sw_w = lay.road_half, lay.sw_w
    if lay.parking:
        obj.bus(b.at(x0 + 36.5, -(road_half - 1.3), 0.0), rng)
        if sw_w[0] > 2.2:
            obj.bus_shelter(b, rng, x0 + 38.0, -(road_half + sw_w[0] - 0.9), -1.0, lay.sw_h)
    else:
        _in_lane(b, rng, occ, lay, obj.bus, x0 + 28.0, 1, 0, 13.0)


def _rig_and_truck(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout, x0: float) -> None:
    """A semi-trailer rig and a truck on the left: parked, or moving in the far lanes, or (a single lane
    each way) the rig driving ahead of the ego at its speed and a truck following."""
    lanes = lay.lanes
    if lay.parking:
        occ.take("park1", x0 + 14, x0 + 58)
        obj.truck(b.at(x0 + 20.0, lay.road_half - 1.25, np.pi), rng)
        obj.semi_trailer(b.at(x0 + 40.0, lay.road_half - 1.3, np.pi), rng)
    elif lanes > 1:
        _in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 24.0, 1, lanes - 1, 20.0)
        _in_lane(b, rng, occ, lay, obj.truck, x0 + 52.0, 1, lanes - 1, 9.0)
    else:
        _in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 22.0, 0, 0, 20.0)
        _in_lane(b, rng, occ, lay, obj.truck, x0 - 20.0, 0, 0, 9.0)


def _cluster_pedestrians(b: SceneBuilder, rng: Rng, lay: _Layout, x0: float) -> None:
    """Pedestrians waiting at the bus stop and walking on the left sidewalk."""
    road_half, sw_w, sw_h = lay.road_half, lay.sw_w, lay.sw_h
    for k in range(int(rng.integers(2, 4))):
        y = -(road_half + sw_w[0] * float(rng.uniform(0.3, 0.7)))
        obj.pedestrian(b.at(x0 + 33.0 + 1.5 * k, y, np.pi / 2, z=sw_h), rng)
    for _ in range(int(rng.integers(2, 5))):
        v = float(rng.choice([0.0, 1.3, -1.3])) * float(rng.uniform(0.7, 1.2))
        x = x0 + float(rng.uniform(5.0, 35.0))
        y = road_half + sw_w[1] * float(rng.uniform(0.3, 0.8))
        obj.pedestrian(b.at(x, y, 0.0 if v >= 0 else np.pi, sw_h, (v, 0.0, 0.0)), rng)


def _in_lane(
    b: SceneBuilder,
    rng: Rng,
    occ: _Occupancy,
    lay: _Layout,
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


# --- the roadside: furniture, walkers, lots -------------------------------------------------------


@dataclass(frozen=True)
class _Side:
    """One side of the main street being furnished."""

    b: SceneBuilder
    occ: _Occupancy
    lay: _Layout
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


def _roadside(
    b: SceneBuilder, streams: Streams, occ: _Occupancy, lay: _Layout, ground: Ground, s: float, si: int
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
    cuts = _cuts(lay, si, pad=1.0)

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
    s = side.s
    obj.building(
        side.b,
        rng,
        x + 0.5,
        x + lot - float(rng.uniform(0.5, 4.0)),
        s * side.front,
        s,
        float(rng.uniform(8, 20)),
    )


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


# --- traffic --------------------------------------------------------------------------------------


def _parked(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout, s: float, si: int) -> None:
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
    return next((make for bound, make in _LANE_VEHICLES if r < bound), obj.motorcycle)


def _traffic(b: SceneBuilder, streams: Streams, occ: _Occupancy, lay: _Layout) -> None:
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


def _lane_traffic(b: SceneBuilder, rng: Rng, occ: _Occupancy, lay: _Layout, si: int, k: int) -> None:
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
