"""The street's cross-section and its reservations: what every step of the world generation shares.

:func:`draw_layout` draws the lanes, median, parking lanes, sidewalks and verges, the lane speeds, where the
clusters of rare classes start and where side streets join; :class:`Occupancy` records the stretches
already taken along each strip so that later steps do not place objects into each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Rng = np.random.Generator
Streams = Callable[[int], Rng]  # loop index -> that loop's random stream
SideStreet = tuple[float, float, float, int]  # x, half width, sidewalk width, side (-1, +1, 0 = both)
SIDES = ((0, -1.0), (1, 1.0))  # side index and sign: 0 right of the road (y < 0), 1 left


@dataclass(frozen=True)
class Layout:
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
        """|y| where the terrain begins on side ``si``: beyond the curb and the sidewalk."""
        return self.road_half + self.sw_w[si]

    def lane_y(self, si: int, k: int) -> float:
        """Centre y of lane ``k`` (0 = innermost) on side ``si`` (0 right, 1 left)."""
        return (-1.0 if si == 0 else 1.0) * (self.m2 + (k + 0.5) * self.lane_w)

    @property
    def ego_y(self) -> float:
        return self.lane_y(0, self.ego_lane)

    @property
    def ego_speed(self) -> float:
        return self.lane_speed[0][self.ego_lane]


class Occupancy:
    """Intervals along x already taken in a named strip (a lane, a parking lane, a sidewalk band)."""

    def __init__(self) -> None:
        self._taken: dict[str, list[tuple[float, float]]] = {}

    def free(self, strip: str, x0: float, x1: float) -> bool:
        """Whether [x0, x1] of ``strip`` is still untaken."""
        return all(x1 <= a or x0 >= b for a, b in self._taken.get(strip, []))

    def take(self, strip: str, x0: float, x1: float) -> None:
        """Mark [x0, x1] of ``strip`` as taken."""
        self._taken.setdefault(strip, []).append((x0, x1))


def draw_layout(rng: Rng, stream: Callable[..., Rng], length: float, ego_speed: float | None) -> Layout:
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
    return Layout(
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


def sidewalk_cuts(lay: Layout, si: int, pad: float = 0.0) -> list[tuple[float, float]]:
    """x intervals where a side street crosses the sidewalk of side ``si``."""
    s = -1 if si == 0 else 1
    return [(xc - half - pad, xc + half + pad) for xc, half, _, side in lay.crosses if side in (0, s)]


def pieces(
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
