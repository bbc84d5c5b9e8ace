"""The ground: a straight road along x on the plane z = 0, painted lines, side streets, and terrain verges.

Raised parts of the ground (sidewalks with their curbs, traffic islands) are boxes in the scene; this module
covers what lies at ground level: asphalt (driveable_surface, with bright lane markings and zebra
crossings), side-street corridors (asphalt at z = 0 running off along y, with their sidewalks as boxes), and
terrain beyond the sidewalks on each side, a plane sloping gently away from the road.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.synth.classes import DRIVEABLE, SIDEWALK, TERRAIN

_EMPTY = np.zeros(0)


@dataclass(frozen=True)
class Ground:
    road_half: float  # asphalt spans |y| <= road_half
    line_y: np.ndarray  # (M,) painted line centres across the road
    line_half: np.ndarray  # (M,) half widths
    line_dash: np.ndarray  # (M,) painted length per period (0 = solid)
    line_period: np.ndarray  # (M,) dash period along x
    line_refl: np.ndarray  # (M,)
    patches: np.ndarray  # (Q, 5) painted rectangles x0, x1, y0, y1, refl
    terrain_y: tuple[float, float]  # |y| where terrain starts, right (y < 0) and left (y > 0) side
    terrain_z: tuple[float, float]  # terrain height at its inner edge, per side
    terrain_slope: tuple[float, float]
    terrain_refl: tuple[float, float]
    asphalt_refl: float
    cross_x: np.ndarray = field(default_factory=lambda: _EMPTY)  # side streets: centre x
    cross_half: np.ndarray = field(default_factory=lambda: _EMPTY)  # half width of their asphalt
    cross_walk: np.ndarray = field(default_factory=lambda: _EMPTY)  # width of their sidewalks
    cross_side: np.ndarray = field(default_factory=lambda: _EMPTY.astype(np.int64))  # -1, +1, 0 = both
    lots: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # paved parking lots: x0, x1, y0, y1

    def terrain_height(self, y: float) -> float:
        """Height of the terrain plane at lateral position ``y`` (beyond the sidewalk)."""
        si = 1 if y > 0 else 0
        return self.terrain_z[si] + self.terrain_slope[si] * (abs(y) - self.terrain_y[si])

    def _corridor(self, x: np.ndarray, y: np.ndarray, with_walks: bool) -> np.ndarray:
        """Points off the main road that lie in a side street (its asphalt, or also its sidewalks)."""
        inside = np.zeros(x.shape, bool)
        for xc, half, walk, side in zip(
            self.cross_x, self.cross_half, self.cross_walk, self.cross_side, strict=False
        ):
            w = half + (walk if with_walks else 0.0)
            m = np.abs(x - xc) <= w
            if side != 0:
                m &= np.sign(y) == side
            inside |= m
        return inside & (np.abs(y) > self.road_half)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Distance along each ray (R,3 origins and directions) to the ground; inf where it never gets
        there."""
        oz, dz = o[:, 2], d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dz < -1e-9, -oz / dz, np.inf)
            x = o[:, 0] + t * d[:, 0]
            y = o[:, 1] + t * d[:, 1]
            side = (y > 0).astype(np.int64)
            s = np.where(side == 1, 1.0, -1.0)
            yt = np.asarray(self.terrain_y)[side]
            a = np.asarray(self.terrain_z)[side]
            b = np.asarray(self.terrain_slope)[side]
            beyond = np.isfinite(t) & (s * y > yt)
            denom = dz - b * s * d[:, 1]
            t_ter = (a - b * yt + b * s * o[:, 1] - oz) / denom
            ok = beyond & (denom < -1e-9) & (t_ter > 0)
            if len(self.cross_x):
                # side streets cut the terrain: a terrain hit inside a corridor falls through to the asphalt
                in_corr = self._corridor(o[:, 0] + t_ter * d[:, 0], o[:, 1] + t_ter * d[:, 1], True)
                flat = self._corridor(x, y, True) | (ok & in_corr)  # the latter: the corridor's side wall
                ok &= ~in_corr
                t = np.where(beyond, np.where(ok, t_ter, np.where(flat, t, np.inf)), t)
            else:
                t = np.where(beyond, np.where(ok, t_ter, np.inf), t)
        return t

    def shade(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class id (uint8) and reflectivity (float32) of ground hits at world (x, y)."""
        ay = np.abs(y)
        on_road = ay <= self.road_half
        side_street = self._corridor(x, y, False) if len(self.cross_x) else np.zeros(x.shape, bool)
        asphalt = on_road | side_street
        yt = np.where(y > 0, self.terrain_y[1], self.terrain_y[0])
        in_walks = self._corridor(x, y, True) if len(self.cross_x) else np.zeros(x.shape, bool)
        paved = np.zeros(x.shape, bool)
        for x0, x1, y0, y1 in self.lots:
            paved |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        asphalt |= paved & (ay > yt)
        label = np.where(asphalt, DRIVEABLE, np.where((ay > yt) & ~in_walks, TERRAIN, SIDEWALK)).astype(
            np.uint8
        )
        # worn asphalt: a slow, deterministic texture so the road is not one flat grey
        wear = np.sin(0.37 * x + 1.3 * np.sin(0.11 * y)) * np.cos(0.23 * y + 0.05 * x)
        refl = self.asphalt_refl * (1.0 + 0.25 * wear)
        for yc, hw, dash, period, r in zip(
            self.line_y, self.line_half, self.line_dash, self.line_period, self.line_refl, strict=False
        ):
            m = on_road & (np.abs(y - yc) <= hw)
            if dash > 0:
                m &= np.mod(x, period) < dash
            refl = np.where(m, r, refl)
        for x0, x1, y0, y1, r in self.patches:
            m = asphalt & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            refl = np.where(m, r, refl)
        t_refl = np.where(y > 0, self.terrain_refl[1], self.terrain_refl[0])
        t_refl = t_refl * (1.0 + 0.3 * np.sin(0.9 * x + 0.7 * y) * np.sin(0.31 * x - 1.1 * y))
        refl = np.where(label == TERRAIN, t_refl, np.where(label == SIDEWALK, 0.18, refl))
        return label, refl.astype(np.float32)
