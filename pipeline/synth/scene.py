"""The simulated world as flat primitive tables: boxes, ellipsoids and vertical frustums.

Each primitive carries a nuScenes-16 class id, a reflectivity (0..1, drives the intensity), an extra range
jitter (foliage is not a hard surface) and a constant velocity (moving actors translate as a whole).
Composite objects (a car, a tree) are several primitives sharing one label and one velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX, ELLIPSOID, FRUSTUM = 0, 1, 2
KIND_NAMES = ("box", "ellipsoid", "frustum")


@dataclass(frozen=True)
class Primitives:
    """One kind of primitive, struct-of-arrays. ``size`` is half extents (box), semi-axes (ellipsoid) or
    (r_bottom, r_top, height) (frustum, whose ``center`` is the bottom centre)."""

    kind: int
    center: np.ndarray  # (K, 3) float64, at time 0
    size: np.ndarray  # (K, 3) float64
    yaw: np.ndarray  # (K,) float64
    label: np.ndarray  # (K,) uint8
    refl: np.ndarray  # (K,) float32
    jitter: np.ndarray  # (K,) float32, extra 1-sigma range noise, metres
    velocity: np.ndarray  # (K, 3) float64, m/s
    porosity: np.ndarray  # (K,) float32, chance that a ray passes through (foliage, glass, mesh fences)

    @property
    def uid(self) -> np.ndarray:
        """A stable id per primitive from its quantised geometry (independent of its index in the table)."""
        q = np.round(np.concatenate([self.center, self.size], 1) * 1000.0).astype(np.int64).view(np.uint64)
        h = np.full(len(q), np.uint64(0xCBF29CE484222325))
        for j in range(q.shape[1]):
            h = (h ^ q[:, j]) * np.uint64(0x100000001B3)
        return h

    def __len__(self) -> int:
        return len(self.label)

    def centers_at(self, t: float) -> np.ndarray:
        """Primitive centres at time ``t`` (seconds since the start of the drive)."""
        return self.center + self.velocity * t


@dataclass
class SceneBuilder:
    """Collects primitives one by one (scene generation is not a hot path) and freezes them to tables."""

    _rows: dict[int, list[tuple]] = field(default_factory=lambda: {BOX: [], ELLIPSOID: [], FRUSTUM: []})

    def _add(
        self,
        kind: int,
        center,
        size,
        yaw: float,
        label: int,
        refl: float,
        jitter: float,
        velocity,
        porosity: float,
    ) -> None:
        self._rows[kind].append(
            (
                tuple(center),
                tuple(size),
                float(yaw),
                int(label),
                float(refl),
                float(jitter),
                tuple(velocity),
                float(porosity),
            )
        )

    def box(
        self,
        center,
        half,
        yaw: float,
        label: int,
        refl: float,
        velocity=(0.0, 0.0, 0.0),
        jitter: float = 0.0,
        porosity: float = 0.0,
    ) -> None:
        self._add(BOX, center, half, yaw, label, refl, jitter, velocity, porosity)

    def ellipsoid(
        self,
        center,
        radii,
        yaw: float,
        label: int,
        refl: float,
        velocity=(0.0, 0.0, 0.0),
        jitter: float = 0.0,
        porosity: float = 0.0,
    ) -> None:
        self._add(ELLIPSOID, center, radii, yaw, label, refl, jitter, velocity, porosity)

    def frustum(
        self,
        base,
        r0: float,
        r1: float,
        height: float,
        label: int,
        refl: float,
        velocity=(0.0, 0.0, 0.0),
        jitter: float = 0.0,
        porosity: float = 0.0,
    ) -> None:
        self._add(FRUSTUM, base, (r0, r1, height), 0.0, label, refl, jitter, velocity, porosity)

    def build(self) -> list[Primitives]:
        out = []
        for kind, rows in self._rows.items():
            if not rows:
                continue
            c, s, y, lab, r, j, v, po = zip(*rows, strict=False)
            out.append(
                Primitives(
                    kind,
                    np.array(c, np.float64),
                    np.array(s, np.float64),
                    np.array(y, np.float64),
                    np.array(lab, np.uint8),
                    np.array(r, np.float32),
                    np.array(j, np.float32),
                    np.array(v, np.float64),
                    np.array(po, np.float32),
                )
            )
        return out


class Frame:
    """A local frame (x, y, yaw) on the ground, to place the parts of a composite object."""

    def __init__(
        self,
        builder: SceneBuilder,
        x: float,
        y: float,
        yaw: float,
        z: float = 0.0,
        velocity=(0.0, 0.0, 0.0),
    ):
        self.b, self.x, self.y, self.z, self.yaw = builder, x, y, z, yaw
        self.c, self.s = np.cos(yaw), np.sin(yaw)
        self.velocity = tuple(velocity)

    def at(self, dx: float, dy: float, dz: float) -> tuple[float, float, float]:
        return (self.x + self.c * dx - self.s * dy, self.y + self.s * dx + self.c * dy, self.z + dz)

    def box(self, dx, dy, z0, z1, length, width, label, refl, jitter=0.0, dyaw=0.0, porosity=0.0) -> None:
        """A box whose footprint is centred at (dx, dy), spanning heights z0..z1."""
        self.b.box(
            self.at(dx, dy, (z0 + z1) / 2),
            (length / 2, width / 2, (z1 - z0) / 2),
            self.yaw + dyaw,
            label,
            refl,
            self.velocity,
            jitter,
            porosity,
        )

    def ellipsoid(self, dx, dy, dz, rx, ry, rz, label, refl, jitter=0.0, porosity=0.0) -> None:
        self.b.ellipsoid(
            self.at(dx, dy, dz),
            (rx, ry, rz),
            self.yaw,
            label,
            refl,
            self.velocity,
            jitter,
            porosity,
        )

    def frustum(self, dx, dy, z0, r0, r1, height, label, refl, jitter=0.0) -> None:
        self.b.frustum(self.at(dx, dy, z0), r0, r1, height, label, refl, self.velocity, jitter)
