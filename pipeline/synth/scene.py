"""The simulated world as flat primitive tables: boxes, ellipsoids and vertical frustums.

Each primitive carries a nuScenes-16 class id, a reflectivity (0..1, drives the intensity), an extra range
jitter (foliage is not a hard surface) and a constant velocity (moving actors translate as a whole).
Composite objects (a car, a tree) are several primitives sharing one label and one velocity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypedDict

import numpy as np

if TYPE_CHECKING:
    from typing_extensions import Unpack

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


Vec = Sequence[float]
STILL: tuple[float, float, float] = (0.0, 0.0, 0.0)
_Row = tuple[tuple[float, ...], tuple[float, ...], float, int, float, float, tuple[float, ...], float]


class Extras(TypedDict, total=False):
    """What a primitive may carry besides its class and reflectivity (all default to nothing)."""

    velocity: Vec  # m/s, a moving actor
    jitter: float  # extra 1-sigma range noise, metres
    porosity: float  # chance that a ray passes through


@dataclass
class SceneBuilder:
    """Collects primitives one by one (scene generation is not a hot path) and freezes them to tables."""

    _rows: dict[int, list[_Row]] = field(default_factory=lambda: {BOX: [], ELLIPSOID: [], FRUSTUM: []})

    def add(
        self,
        kind: int,
        center: Vec,
        size: Vec,
        yaw: float,
        label: int,
        refl: float,
        velocity: Vec = STILL,
        jitter: float = 0.0,
        porosity: float = 0.0,
    ) -> None:
        """One primitive of ``kind``; ``size`` as :class:`Primitives` holds it for that kind."""
        row = (tuple(center), tuple(size), float(yaw), int(label), float(refl), float(jitter))
        self._rows[kind].append((*row, tuple(velocity), float(porosity)))

    def box(
        self, center: Vec, half: Vec, yaw: float, label: int, refl: float, **extra: Unpack[Extras]
    ) -> None:
        """A box of half extents ``half`` rotated about z by ``yaw``."""
        self.add(BOX, center, half, yaw, label, refl, **extra)

    def ellipsoid(
        self, center: Vec, radii: Vec, yaw: float, label: int, refl: float, **extra: Unpack[Extras]
    ) -> None:
        """An ellipsoid of semi-axes ``radii`` rotated about z by ``yaw``."""
        self.add(ELLIPSOID, center, radii, yaw, label, refl, **extra)

    def frustum(
        self, base: Vec, r0: float, r1: float, height: float, label: int, refl: float, **extra: Unpack[Extras]
    ) -> None:
        """A vertical truncated cone standing on ``base``: radius ``r0`` at the bottom, ``r1`` at the top."""
        self.add(FRUSTUM, base, (r0, r1, height), 0.0, label, refl, **extra)

    def span_x(
        self,
        x0: float,
        x1: float,
        y: float,
        z: float,
        half_y: float,
        half_z: float,
        label: int,
        refl: float,
        **extra: Unpack[Extras],
    ) -> None:
        """An axis-aligned box running along x from ``x0`` to ``x1``, centred at (``y``, ``z``) across."""
        self.add(BOX, ((x0 + x1) / 2, y, z), ((x1 - x0) / 2, half_y, half_z), 0.0, label, refl, **extra)

    def at(self, x: float, y: float, yaw: float, z: float = 0.0, velocity: Vec = STILL) -> Frame:
        """A local frame on the ground at (x, y, z) heading ``yaw``, to place a composite object in."""
        return Frame(self, x, y, yaw, z, velocity)

    def build(self) -> list[Primitives]:
        """The collected primitives as one table per kind present (box, ellipsoid, frustum order)."""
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
    """A local frame (x, y, yaw) on the ground, to place the parts of a composite object; every part moves
    with the frame's ``velocity``."""

    def __init__(
        self, builder: SceneBuilder, x: float, y: float, yaw: float, z: float = 0.0, velocity: Vec = STILL
    ) -> None:
        self.b, self.x, self.y, self.z, self.yaw = builder, x, y, z, yaw
        self.c, self.s = float(np.cos(yaw)), float(np.sin(yaw))
        self.velocity = tuple(velocity)

    def at(self, dx: float, dy: float, dz: float) -> tuple[float, float, float]:
        """The world position of the local offset (dx, dy, dz)."""
        return (self.x + self.c * dx - self.s * dy, self.y + self.s * dx + self.c * dy, self.z + dz)

    def box(
        self,
        dx: float,
        dy: float,
        z0: float,
        z1: float,
        length: float,
        width: float,
        label: int,
        refl: float,
        porosity: float = 0.0,
    ) -> None:
        """A box whose footprint is centred at (dx, dy), spanning heights z0..z1."""
        center = self.at(dx, dy, (z0 + z1) / 2)
        half = (length / 2, width / 2, (z1 - z0) / 2)
        self.b.box(center, half, self.yaw, label, refl, velocity=self.velocity, porosity=porosity)

    def ellipsoid(self, offset: Vec, radii: Vec, label: int, refl: float) -> None:
        """An ellipsoid centred at the local ``offset`` (dx, dy, dz), its axes along the frame's."""
        self.b.ellipsoid(self.at(*offset), radii, self.yaw, label, refl, velocity=self.velocity)

    def frustum(self, offset: Vec, r0: float, r1: float, height: float, label: int, refl: float) -> None:
        """A vertical truncated cone standing at the local ``offset`` (dx, dy, z0)."""
        self.b.frustum(self.at(*offset), r0, r1, height, label, refl, velocity=self.velocity)
