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

from dataclasses import dataclass, replace

import numpy as np

from pipeline.synth import objects as obj
from pipeline.synth.classes import OTHER_FLAT, SIDEWALK
from pipeline.synth.ground import Ground
from pipeline.synth.scene import Primitives, SceneBuilder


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
    lane_speed: tuple[tuple[float, ...], tuple[float, ...]]
    crosses: tuple[tuple[float, float, float, int], ...]  # side streets: x, half width, sidewalk, side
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

    def stream(*k: int) -> np.random.Generator:
        return np.random.default_rng([seed, 7031, *k])

    rng = stream(0)
    x_min, x_max = -170.0, length + 170.0
    lanes = int(rng.choice([1, 2, 3], p=[0.5, 0.4, 0.1]))
    lane_w = float(rng.uniform(3.1, 3.6))
    median_w = float(rng.uniform(1.4, 3.0)) if (lanes >= 2 and rng.random() < 0.6) else 0.0
    parking = bool(rng.random() < 0.7)
    m2 = median_w / 2
    drive_half = m2 + lanes * lane_w
    road_half = drive_half + (2.3 if parking else 0.0)
    sw_h = float(rng.uniform(0.12, 0.18))
    sw_w = (float(rng.uniform(1.8, 4.0)), float(rng.uniform(1.8, 4.0)))
    verge = tuple(
        float(rng.choice([0.0, rng.uniform(1.0, 3.0), rng.uniform(3.0, 7.0)], p=[0.3, 0.4, 0.3]))
        for _ in range(2)
    )
    ego_lane = lanes - 1 if rng.random() < 0.6 else int(rng.integers(lanes))  # lane 0 = innermost
    ego_speed = float(ego_speed if ego_speed is not None else rng.uniform(5.0, 10.0))
    speeds = tuple(
        tuple(
            ego_speed if (si == 0 and k == ego_lane) else float(rng.uniform(5.0, 13.0)) for k in range(lanes)
        )
        for si in range(2)
    )
    paint = float(rng.uniform(0.45, 0.7))
    centre_solid = bool(rng.random() < 0.5)

    # cluster starts and side streets (kept out of the clusters)
    rs = stream(9)
    starts = [float(rs.uniform(5.0, 9.0))] + [float(x) for x in np.arange(140.0, length + 40.0, 140.0)]
    crosses = []
    rs = stream(8)
    x = x_min + float(rs.uniform(0, 60))
    while x < x_max:
        half = float(rs.choice([3.0, rs.uniform(3.2, 3.6), rs.uniform(5.5, 7.0)], p=[0.2, 0.5, 0.3]))
        walk = float(rs.uniform(1.5, 3.0))
        side = int(rs.choice([-1, 1, 0], p=[0.3, 0.3, 0.4]))
        if all(x + half + walk + 8 < x0 - 10 or x - half - walk - 8 > x0 + 60 for x0 in starts):
            crosses.append((x, half, walk, side))
        x += float(rs.uniform(60, 150))
    lay = _Layout(
        lanes,
        lane_w,
        m2,
        parking,
        drive_half,
        road_half,
        sw_h,
        sw_w,
        verge,
        ego_lane,
        speeds,
        tuple(crosses),
        x_min,
        x_max,
    )

    b = SceneBuilder()
    occ = _Occupancy()
    ground = _ground(lay, rng, paint, centre_solid, stream(10))
    _sidewalks_and_median(b, stream(1), occ, lay)
    _guaranteed(b, stream(2), occ, lay, starts)
    for i, (xc, half, walk, side) in enumerate(lay.crosses):
        _side_street(b, stream(11, i), occ, lay, xc, half, walk, side)
    lots: list[list[float]] = []
    for si, s in enumerate((-1.0, 1.0)):
        lots += _roadside(b, lambda k, si=si: stream(3 + si, k), occ, lay, ground, s, si)
        if parking:
            _parked(b, stream(5 + si), occ, lay, s, si)
    _traffic(b, lambda k: stream(7, k), occ, lay)
    ground = replace(ground, lots=np.array(lots, np.float64).reshape(-1, 4))
    return Street(
        ground=ground,
        primitives=b.build(),
        ego_y=lay.ego_y,
        ego_speed=ego_speed,
        sidewalk_height=sw_h,
    )


def _ground(lay: _Layout, rng, paint: float, centre_solid: bool, rc) -> Ground:
    """Painted lines, zebra crossings and the side-street corridors of the ground."""
    ly, lh, ld, lp, lr = [], [], [], [], []

    def line(y: float, half: float, dash: float, period: float, refl: float) -> None:
        ly.append(y), lh.append(half), ld.append(dash), lp.append(period), lr.append(refl)

    m2, drive_half = lay.m2, lay.drive_half
    if m2 == 0.0:
        if centre_solid:
            line(0.12, 0.06, 0, 1, paint * 0.8), line(-0.12, 0.06, 0, 1, paint * 0.8)
        else:
            line(0.0, 0.07, 3.0, 9.0, paint)
    for s in (-1.0, 1.0):
        for k in range(1, lay.lanes):
            line(s * (m2 + k * lay.lane_w), 0.07, 3.0, 9.0, paint)
        line(s * (drive_half - 0.15), 0.08, 0, 1, paint)
        if m2 > 0:
            line(s * (m2 + 0.2), 0.07, 0, 1, paint)
    patches = []
    crossings = [float(x) for x in np.arange(rc.uniform(25, 60), lay.x_max, rc.uniform(90, 160))]
    crossings += [xc - half - 3.5 for xc, half, _, _ in lay.crosses]
    for xc in crossings:
        for yy in np.arange(-drive_half + 0.4, drive_half - 0.4, 1.0):
            if m2 > 0 and abs(yy + 0.25) < m2:
                continue
            patches.append((xc - 2.0, xc + 2.0, yy, yy + 0.5, paint))
        patches.append((xc - 3.0, xc - 2.6, -drive_half, -m2, paint))  # stop lines
        patches.append((xc + 2.6, xc + 3.0, m2, drive_half, paint))
    for (
        xc,
        half,
        _,
        side,
    ) in lay.crosses:  # side streets: dashed centre line and a stop line at the mouth
        for s in (-1.0, 1.0) if side == 0 else (float(side),):
            y_mouth = s * (lay.road_half + 1.5)
            for y0 in np.arange(lay.road_half + 3.0, lay.road_half + 70.0, 9.0):
                patches.append(
                    (
                        xc - 0.07,
                        xc + 0.07,
                        min(s * y0, s * (y0 + 3)),
                        max(s * y0, s * (y0 + 3)),
                        paint,
                    )
                )
            x_lane = (
                (xc - half, xc) if s > 0 else (xc, xc + half)
            )  # the lane that drives toward the main road
            patches.append(
                (
                    x_lane[0],
                    x_lane[1],
                    min(y_mouth, y_mouth + s * 0.4),
                    max(y_mouth, y_mouth + s * 0.4),
                    paint,
                )
            )
    for xm in np.arange(lay.x_min + rc.uniform(0, 30), lay.x_max, rc.uniform(15, 40)):  # manhole covers
        ym = float(rc.uniform(-drive_half + 0.8, drive_half - 0.8))
        patches.append((xm - 0.35, xm + 0.35, ym - 0.35, ym + 0.35, float(rc.uniform(0.1, 0.2))))
    for xc in crossings:  # straight-ahead arrows before each crossing, in every lane of both directions
        for s in (-1.0, 1.0):
            for k in range(lay.lanes):
                yc = lay.lane_y(0 if s < 0 else 1, k)
                xa = xc + s * 12.0  # upstream of the crossing for that direction
                patches.append((xa - 2.5, xa + 2.5, yc - 0.1, yc + 0.1, paint))
                patches.append((xa - s * 3.3 - 0.6, xa - s * 3.3 + 0.6, yc - 0.4, yc + 0.4, paint))
    cx = np.array([c[0] for c in lay.crosses], np.float64)
    return Ground(
        road_half=lay.road_half,
        line_y=np.array(ly),
        line_half=np.array(lh),
        line_dash=np.array(ld),
        line_period=np.array(lp),
        line_refl=np.array(lr),
        patches=np.array(patches, np.float64).reshape(-1, 5),
        terrain_y=(lay.terrain_y(0), lay.terrain_y(1)),
        terrain_z=(lay.sw_h - 0.05, lay.sw_h - 0.05),
        terrain_slope=(float(rng.uniform(-0.01, 0.03)), float(rng.uniform(-0.01, 0.03))),
        terrain_refl=(float(rng.uniform(0.12, 0.25)), float(rng.uniform(0.12, 0.25))),
        asphalt_refl=float(rng.uniform(0.035, 0.07)),
        cross_x=cx,
        cross_half=np.array([c[1] for c in lay.crosses], np.float64),
        cross_walk=np.array([c[2] for c in lay.crosses], np.float64),
        cross_side=np.array([c[3] for c in lay.crosses], np.int64),
    )


def _cuts(lay: _Layout, si: int, pad: float = 0.0) -> list[tuple[float, float]]:
    """x intervals where a side street crosses the sidewalk of side ``si``."""
    s = -1 if si == 0 else 1
    return [(xc - half - pad, xc + half + pad) for xc, half, _, side in lay.crosses if side in (0, s)]


def _segments(x0: float, x1: float, cuts: list[tuple[float, float]], step: float = 10.0):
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


def _sidewalks_and_median(b, rng, occ, lay: _Layout) -> None:
    """Sidewalks (their road-side faces are the curbs), cut where side streets join, and the median."""
    for si, s in enumerate((-1.0, 1.0)):
        yc = s * (lay.road_half + lay.sw_w[si] / 2)
        refl = float(rng.uniform(0.14, 0.26))
        for a, e in _segments(lay.x_min, lay.x_max, _cuts(lay, si)):
            b.box(
                ((a + e) / 2, yc, lay.sw_h / 2),
                ((e - a) / 2, lay.sw_w[si] / 2, lay.sw_h / 2),
                0.0,
                SIDEWALK,
                refl,
            )
        for a, e in _cuts(lay, si, pad=6.0):
            occ.take(f"park{si}", a, e)
            occ.take(f"side{si}", a + 5.0, e - 5.0)
    both = [(xc - h - 3, xc + h + 3) for xc, h, _, _ in lay.crosses]
    if lay.m2 > 0:
        x = lay.x_min
        while x < lay.x_max:
            seg = float(rng.uniform(20, 60))
            plant = rng.random() < 0.5
            for a, e in _segments(x, x + seg, both, step=1e9):
                b.box(
                    ((a + e) / 2, 0.0, lay.sw_h / 2),
                    ((e - a) / 2, lay.m2, lay.sw_h / 2),
                    0.0,
                    OTHER_FLAT,
                    float(rng.uniform(0.12, 0.25)),
                )
                if plant:
                    for tx in np.arange(a + 4, e - 2, 10.0):
                        if lay.m2 > 0.9:
                            obj.tree(b, rng, float(tx), 0.0, lay.sw_h, 0.8)
                        else:
                            obj.bush(b, rng, float(tx), 0.0, lay.sw_h)
            x += seg + float(rng.uniform(6, 14))
    else:  # traffic islands (pedestrian refuges) here and there along the centre line
        for ix in np.arange(lay.x_min + rng.uniform(0, 80), lay.x_max, rng.uniform(70, 130)):
            if all(ix + 7 < a or ix - 7 > e for a, e in both):
                _island(b, rng, float(ix), lay.sw_h)


def _side_street(b, rng, occ, lay: _Layout, xc: float, half: float, walk: float, side: int) -> None:
    """A side street joining at x = ``xc``: its sidewalks, corner furniture, and cars waiting at the mouth."""
    for s in (-1.0, 1.0) if side == 0 else (float(side),):
        si = 0 if s < 0 else 1
        occ.take(f"verge{si}", xc - half - walk - 1.0, xc + half + walk + 1.0)
        refl = float(rng.uniform(0.14, 0.26))
        y0 = lay.road_half
        for ya in np.arange(y0, y0 + 70.0, 10.0):
            for sx in (-1.0, 1.0):
                b.box(
                    (xc + sx * (half + walk / 2), s * (ya + 5.0), lay.sw_h / 2),
                    (walk / 2, 5.0, lay.sw_h / 2),
                    0.0,
                    SIDEWALK,
                    refl,
                )
        for sx in (-1.0, 1.0):  # corner traffic lights and a few trees along the side street
            obj.traffic_light(b, rng, xc + sx * (half + 0.4), s * (y0 + 0.6), -s)
            for ty in np.arange(y0 + rng.uniform(6, 10), y0 + 60.0, rng.uniform(8, 14)):
                if walk > 2.0 and rng.random() < 0.6:
                    obj.tree(b, rng, xc + sx * (half + walk - 0.8), s * float(ty), lay.sw_h)
                elif rng.random() < 0.3:
                    obj.street_light(b, rng, xc + sx * (half + 0.4), s * float(ty), 0.0)
        # buildings along the side street beyond the main street's lots, facades facing the side street
        for sx in (-1.0, 1.0):
            for ya in np.arange(lay.terrain_y(si) + lay.verge[si] + 24.0, y0 + 70.0, rng.uniform(14, 24)):
                if rng.random() < 0.6:
                    depth, length = float(rng.uniform(8, 14)), float(rng.uniform(8, 13))
                    bx = xc + sx * (half + walk + rng.uniform(1.0, 4.0) + depth / 2)
                    obj.block(b, rng, bx, s * float(ya), depth / 2, length / 2)
        # cars waiting at the stop line, facing the main road; parked cars further up
        x_lane = xc - s * half / 2
        if rng.random() < 0.7:
            yy = s * (lay.road_half + 2.0)
            for _ in range(int(rng.integers(1, 3))):
                length = obj.car(b, rng, x_lane, yy + s * 2.4, -s * np.pi / 2)
                yy += s * (length + rng.uniform(1.0, 2.5))
        for ty in np.arange(lay.road_half + 15.0, lay.road_half + 60.0, rng.uniform(6, 12)):
            if half > 5.0 and rng.random() < 0.6:
                obj.car(b, rng, xc + s * (half - 1.1), s * float(ty), s * np.pi / 2)


def _guaranteed(b, rng, occ, lay: _Layout, starts: list[float]) -> None:
    """The cluster of rare classes just ahead of the start (and, on long drives, again further on).

    Along x from the cluster start x0, right (ego) side: parked two-wheelers, a construction zone, a bus
    stop, with the parking lane kept clear so that parked cars do not hide them; left side: a parked
    semi-trailer rig and a truck (or, without parking lanes, the same moving in the far lanes).
    """
    road_half, drive_half, sw_h, sw_w, parking, lanes = (
        lay.road_half,
        lay.drive_half,
        lay.sw_h,
        lay.sw_w,
        lay.parking,
        lay.lanes,
    )
    for x0 in starts:
        occ.take("park0", x0 - 8, x0 + 45)
        occ.take("side0", x0 - 1, x0 + 25)
        occ.take("verge0", x0 + 4, x0 + 25)
        # parked bicycles and a motorcycle on the right sidewalk
        ys = -(road_half + min(sw_w[0] * 0.6, 1.4))
        for k in range(int(rng.integers(2, 5))):
            obj.bicycle(b, rng, x0 + 0.8 * k, ys, np.pi / 2 + rng.normal(0, 0.05), z=sw_h, rider=False)
        obj.motorcycle(
            b,
            rng,
            x0 + 4.0,
            -(road_half - 0.9) if parking else ys,
            0.3,
            z=0.0 if parking else sw_h,
            rider=False,
        )
        # construction zone: cones along the edge, barriers, a machine behind them
        zx, zone_len = x0 + 8.0, 15.0
        if parking:  # the parking lane and the sidewalk behind it are closed
            y_cones, z_cones = drive_half + 0.35, 0.0
            y_barrier, z_barrier = drive_half + 1.1, 0.0
            y_machine = road_half + 2.0
        else:  # the works are on the verge; cones along the curb
            y_cones, z_cones = road_half + 0.3, sw_h
            y_barrier, z_barrier = lay.terrain_y(0) + 0.6, sw_h - 0.05
            y_machine = lay.terrain_y(0) + 3.2
        for cx in np.arange(zx, zx + zone_len, 2.5):
            obj.traffic_cone(
                b,
                rng,
                float(cx + rng.normal(0, 0.1)),
                -float(y_cones + rng.normal(0, 0.05)),
                z_cones,
            )
        bx = zx + 1.0
        while bx < zx + zone_len - 2:
            L = obj.barrier(b, rng, bx + 1.0, -y_barrier, 0.0, z=z_barrier)
            bx += L + 0.15
        obj.construction_vehicle(
            b, rng, zx + zone_len / 2, -y_machine, float(rng.choice([0.0, np.pi])), z=sw_h
        )
        # a bus at a stop on the right, or passing the other way
        if parking:
            obj.bus(b, rng, x0 + 36.5, -(road_half - 1.3), 0.0)
            if sw_w[0] > 2.2:
                obj.bus_shelter(b, rng, x0 + 38.0, -(road_half + sw_w[0] - 0.9), -1.0, sw_h)
        else:
            _in_lane(b, rng, occ, lay, obj.bus, x0 + 28.0, 1, 0, 13.0)
        # a semi-trailer rig and a truck on the left
        if parking:
            occ.take("park1", x0 + 14, x0 + 58)
            obj.truck(b, rng, x0 + 20.0, road_half - 1.25, np.pi)
            obj.semi_trailer(b, rng, x0 + 40.0, road_half - 1.3, np.pi)
        elif lanes > 1:
            _in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 24.0, 1, lanes - 1, 20.0)
            _in_lane(b, rng, occ, lay, obj.truck, x0 + 52.0, 1, lanes - 1, 9.0)
        else:  # a single lane each way: the rig drives ahead of the ego at its speed, a truck follows
            _in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 22.0, 0, 0, 20.0)
            _in_lane(b, rng, occ, lay, obj.truck, x0 - 20.0, 0, 0, 9.0)
        # other_flat: a low lane delimiter beside the parking lane, or a traffic island on the centre line
        if parking:
            dl = float(rng.uniform(6.0, 12.0))
            b.box(
                (x0 - 6.0 + dl / 2, -(drive_half + 0.05), 0.05),
                (dl / 2, 0.12, 0.05),
                0.0,
                OTHER_FLAT,
                0.3,
            )
        if lay.m2 == 0.0:
            _island(b, rng, x0 + 8.0, sw_h)
        # two-wheelers riding: a cyclist at the right road edge, a motorcycle and a car coming the other way
        obj.bicycle(b, rng, x0 + 14.0, -(drive_half - 0.5), 0.0, (lay.ego_speed * 0.5, 0.0, 0.0))
        _in_lane(b, rng, occ, lay, obj.motorcycle, x0 + 13.0, 1, 0, 2.5)
        _in_lane(b, rng, occ, lay, obj.car, x0 + 2.0, 1, 0, 5.0)
        # pedestrians: waiting at the bus stop and walking on the left sidewalk
        for k in range(int(rng.integers(2, 4))):
            obj.pedestrian(
                b,
                rng,
                x0 + 33.0 + 1.5 * k,
                -(road_half + sw_w[0] * float(rng.uniform(0.3, 0.7))),
                np.pi / 2,
                z=sw_h,
            )
        for _ in range(int(rng.integers(2, 5))):
            v = float(rng.choice([0.0, 1.3, -1.3])) * float(rng.uniform(0.7, 1.2))
            obj.pedestrian(
                b,
                rng,
                x0 + float(rng.uniform(5.0, 35.0)),
                road_half + sw_w[1] * float(rng.uniform(0.3, 0.8)),
                0.0 if v >= 0 else np.pi,
                (v, 0.0, 0.0),
                z=sw_h,
            )


def _island(b, rng, x: float, sw_h: float) -> None:
    """A narrow raised traffic island on the centre line (other_flat) with a keep-right sign and a bollard."""
    half = float(rng.uniform(3.0, 6.0))
    b.box((x, 0.0, sw_h / 2), (half, 0.45, sw_h / 2), 0.0, OTHER_FLAT, float(rng.uniform(0.15, 0.3)))
    obj.sign_post(b, rng, x + half - 0.4, 0.0, 0.0)
    obj.bollard(b, x - half + 0.4, 0.0)


def _in_lane(b, rng, occ, lay: _Layout, make, x: float, si: int, k: int, length: float) -> None:
    """Place a vehicle in lane ``k`` of side ``si`` (0 right, 1 left), moving with that lane's speed."""
    vx = (1.0 if si == 0 else -1.0) * lay.lane_speed[si][k]
    occ.take(f"lane{si}{k}", x - length / 2 - 6, x + length / 2 + 6)
    make(b, rng, x, lay.lane_y(si, k), 0.0 if vx > 0 else np.pi, (vx, 0.0, 0.0))


def _roadside(b, streams, occ, lay: _Layout, ground: Ground, s: float, si: int) -> list[list[float]]:
    """Street furniture on one sidewalk, then lots (buildings, yards, parks, car parks) behind the verge.

    ``streams(k)`` gives the random stream of loop k. Returns the paved car parks as [x0, x1, y0, y1]."""
    lots: list[list[float]] = []
    road_half, sw_h, sw_w, terrain_y, verge = (
        lay.road_half,
        lay.sw_h,
        lay.sw_w[si],
        lay.terrain_y(si),
        lay.verge[si],
    )
    cuts = _cuts(lay, si, pad=1.0)

    def on_walk(x0: float, x1: float) -> bool:
        return occ.free(f"side{si}", x0, x1) and all(x1 < a or x0 > e for a, e in cuts)

    rng = streams(0)
    curb_y = s * (road_half + 0.45)
    x = lay.x_min + float(rng.uniform(0, 20))
    while x < lay.x_max:  # street lights with trees / signs between them
        if on_walk(x - 1, x + 1):
            obj.street_light(b, rng, x, curb_y, -s)
        gap = float(rng.uniform(22, 38))
        for tx in np.arange(x + rng.uniform(3, 6), x + gap - 3, rng.uniform(6, 12)):
            if not on_walk(tx - 1.5, tx + 1.5):
                continue
            r = rng.random()
            if r < 0.45 and sw_w > 2.2:
                obj.tree(b, rng, float(tx), s * (road_half + 1.0), sw_h)
            elif r < 0.6:
                obj.sign_post(b, rng, float(tx), curb_y, 0.0)
            elif r < 0.7:
                obj.bin_or_box(b, rng, float(tx), s * (terrain_y - 0.5), sw_h)
            elif r < 0.78:
                obj.traffic_light(b, rng, float(tx), curb_y, -s)
            elif r < 0.85:
                for k in range(3):
                    obj.bollard(b, float(tx) + 1.2 * k, curb_y)
            elif r < 0.9:
                obj.hydrant(b, rng, float(tx), curb_y, sw_h)
            elif r < 0.95 and sw_w > 2.5:
                obj.planter(b, rng, float(tx), s * (terrain_y - 0.6), sw_h)
        x += gap
    # pedestrians walking along the sidewalk (they cross side streets at the corners)
    rng = streams(1)
    for px in np.arange(lay.x_min + rng.uniform(0, 30), lay.x_max, rng.uniform(12, 35)):
        v = float(rng.choice([1.0, -1.0]) * rng.uniform(0.9, 1.6))
        py = s * (road_half + sw_w * float(rng.uniform(0.35, 0.85)))
        obj.pedestrian(b, rng, float(px), py, 0.0 if v > 0 else np.pi, (v, 0.0, 0.0), z=sw_h)
    # lots
    rng = streams(2)
    x = lay.x_min
    front = terrain_y + verge
    while x < lay.x_max:
        lot = float(rng.uniform(10, 35))
        kind = rng.choice(["building", "yard", "park", "open", "parking"], p=[0.5, 0.2, 0.14, 0.08, 0.08])
        if not occ.free(f"verge{si}", x, x + lot):
            x += 3.0  # works, a side street or other placed objects here
            continue
        if kind == "building":
            obj.building(
                b,
                rng,
                x + 0.5,
                x + lot - float(rng.uniform(0.5, 4.0)),
                s * front,
                s,
                float(rng.uniform(8, 20)),
            )
        elif kind == "yard":
            fy = s * (front + 0.3)
            obj.fence(b, rng, x + 0.5, x + lot - 0.5, fy, sw_h - 0.05)
            for tx in np.arange(x + 2, x + lot - 2, rng.uniform(4, 9)):
                (obj.tree if rng.random() < 0.5 else obj.bush)(
                    b, rng, float(tx), s * (front + rng.uniform(2, 6)), sw_h - 0.05
                )
            if rng.random() < 0.6:
                obj.building(b, rng, x + 2, x + lot - 2, s * (front + 9.0), s, float(rng.uniform(8, 14)))
        elif kind == "park":
            if rng.random() < 0.5:
                obj.hedge(b, rng, x + 0.5, x + lot - 0.5, s * (front + 0.6), sw_h - 0.05)
            for _ in range(int(rng.integers(2, 7))):
                obj.tree(
                    b,
                    rng,
                    float(x + rng.uniform(1, lot - 1)),
                    s * (front + rng.uniform(2, 18)),
                    sw_h - 0.05,
                    scale=1.2,
                )
        elif kind == "parking":  # a paved lot with cars parked nose-in, and a low hedge at the back
            depth = float(rng.uniform(12, 18))
            ya, yb = terrain_y, front + depth
            lots.append([x, x + lot, min(s * ya, s * yb), max(s * ya, s * yb)])
            for px in np.arange(x + 1.5, x + lot - 1.5, 2.6):
                if rng.random() < 0.7:
                    yy = s * (front + 3.0)
                    obj.car(
                        b,
                        rng,
                        float(px),
                        yy,
                        s * np.pi / 2 + (np.pi if rng.random() < 0.3 else 0.0),
                        z=ground.terrain_height(yy),
                    )
            if rng.random() < 0.6:
                obj.hedge(b, rng, x + 0.5, x + lot - 0.5, s * (yb + 0.5), ground.terrain_height(s * yb))
        else:
            if verge > 1.5 and rng.random() < 0.5:
                for tx in np.arange(x + 2, x + lot - 2, rng.uniform(3, 8)):
                    obj.bush(b, rng, float(tx), s * (terrain_y + verge / 2), sw_h - 0.05)
            if rng.random() < 0.5:
                obj.fence(b, rng, x + 0.5, x + lot - 0.5, s * (front + rng.uniform(3, 12)), sw_h - 0.05)
        x += lot
    return lots


def _parked(b, rng, occ, lay: _Layout, s: float, si: int) -> None:
    """Parked vehicles, nose to tail with gaps, in the parking lane of one side."""
    y = s * (lay.road_half - 1.1)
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
        yaw = 0.0 if s < 0 else np.pi
        yy = y + rng.normal(0, 0.08)
        xc = x + length / 2
        if length == 4.8:
            got = obj.car(b, rng, xc, yy, yaw + rng.normal(0, 0.02))
        elif length == 7.5:
            got = obj.truck(b, rng, xc, yy, yaw)
        elif length == 2.2:
            obj.motorcycle(b, rng, xc, y - s * 0.4, yaw + 0.3, rider=False)
            got = 2.2
        else:
            got = obj.semi_trailer(b, rng, xc, yy, yaw, with_tractor=False)
        occ.take(f"park{si}", x, x + got)
        x += got + float(rng.uniform(0.6, 2.0))


def _traffic(b, streams, occ, lay: _Layout) -> None:
    """Moving vehicles in every lane; one speed per lane so that nobody runs into anybody."""
    ego_speed = lay.ego_speed
    for si, s in enumerate((-1.0, 1.0)):
        for k in range(lay.lanes):
            y = lay.lane_y(si, k)
            own = si == 0 and k == lay.ego_lane
            rng = streams(10 * si + k)
            vx = -s * lay.lane_speed[si][k]  # right-hand traffic: y < 0 drives +x
            yaw = 0.0 if vx > 0 else np.pi
            x = lay.x_min + float(rng.uniform(0, 30))
            while x < lay.x_max:
                r = rng.random()
                kind = (
                    "car"
                    if r < 0.78
                    else "truck"
                    if r < 0.86
                    else "bus"
                    if r < 0.9
                    else "semi"
                    if r < 0.93
                    else "moto"
                )
                xc = x + 10.0  # centre guess; actual length is returned
                # keep clear of the ego in its own lane, and beside it during the first second elsewhere
                rel = xc + (vx - ego_speed) * np.array([0.0, 0.5, 1.0])
                clash = (own and -16.0 < xc < 16.0) or (si == 0 and bool(np.any(np.abs(rel) < 14.0)))
                if clash or not occ.free(f"lane{si}{k}", xc - 10.0, xc + 10.0):
                    x += 8.0
                    continue
                yy = y + float(rng.normal(0, 0.15))
                vel = (vx, 0.0, 0.0)
                if kind == "car":
                    length = obj.car(b, rng, xc, yy, yaw, vel)
                elif kind == "truck":
                    length = obj.truck(b, rng, xc, yy, yaw, vel)
                elif kind == "bus":
                    length = obj.bus(b, rng, xc, yy, yaw, vel)
                elif kind == "semi":
                    length = obj.semi_trailer(b, rng, xc, yy, yaw, vel)
                else:
                    obj.motorcycle(b, rng, xc, yy, yaw, vel)
                    length = 2.2
                x = xc + length / 2 + float(rng.uniform(6, 30))
        # cyclists near the right edge of each direction
        rng = streams(100 + si)
        for cx in np.arange(lay.x_min + rng.uniform(0, 60), lay.x_max, rng.uniform(60, 140)):
            v = -s * float(rng.uniform(3.5, 6.0))
            obj.bicycle(
                b,
                rng,
                float(cx),
                s * (lay.drive_half - 0.5),
                0.0 if v > 0 else np.pi,
                (v, 0.0, 0.0),
            )
