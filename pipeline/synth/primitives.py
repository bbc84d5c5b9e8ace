"""Ray / primitive intersection on flat arrays of (ray, primitive) pairs.

Every function takes the pairs' ray origins ``o`` (P, 3), their unit directions ``d`` (P, 3) and the pairs'
primitive parameters (already gathered per pair), and returns the distance to the first entry hit ``t``
(P,) (``inf`` where the ray misses or starts inside) plus the outward surface normal (P, 3). Everything is
vectorised over pairs; there is no loop over rays or primitives.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9
_T_MIN = 1e-3


def _rotate_z(v: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The xy components of ``v`` (P, 2+) rotated by the angle whose cos / sin are given."""
    return cos * v[:, 0] - sin * v[:, 1], sin * v[:, 0] + cos * v[:, 1]


def _to_local(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ray origin and direction in each primitive's frame (translated to ``center``, rotated by -yaw), and
    the cos / sin of the yaw to turn normals back."""
    c, s = np.cos(yaw), np.sin(yaw)
    rel = o - center
    lx, ly = _rotate_z(rel, c, -s)
    dx, dy = _rotate_z(d, c, -s)
    return np.stack([lx, ly, rel[:, 2]], 1), np.stack([dx, dy, d[:, 2]], 1), c, s


def _to_world_normal(n: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """A normal in the primitive's frame turned back to the world by the yaw whose cos / sin are given."""
    nx, ny = _rotate_z(n, c, s)
    return np.stack([nx, ny, n[:, 2]], 1)


def hit_boxes(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes rotated about z by ``yaw``: ``center`` (P,3), ``half`` extents (P,3). Slab method."""
    lo, ld, c, s = _to_local(o, d, center, yaw)
    safe = np.where(np.abs(ld) < _EPS, np.where(ld < 0, -_EPS, _EPS), ld)
    inv = 1.0 / safe
    t1 = (-half - lo) * inv
    t2 = (half - lo) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    axis = np.argmax(tmin, axis=1)
    t_near = np.take_along_axis(tmin, axis[:, None], 1)[:, 0]
    t_far = tmax.min(axis=1)
    hit = (t_near <= t_far) & (t_near > _T_MIN)
    t = np.where(hit, t_near, np.inf)
    n = np.zeros_like(lo)
    rows = np.arange(len(axis))
    n[rows, axis] = -np.sign(safe[rows, axis])
    return t, _to_world_normal(n, c, s)


def hit_ellipsoids(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, radii: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoids with semi-axes ``radii`` (P,3) rotated about z by ``yaw``."""
    lo, ld, c, s = _to_local(o, d, center, yaw)
    lo = lo / radii
    ld = ld / radii
    a = np.einsum("ij,ij->i", ld, ld)
    b = 2.0 * np.einsum("ij,ij->i", lo, ld)
    cc = np.einsum("ij,ij->i", lo, lo) - 1.0
    disc = b * b - 4.0 * a * cc
    root = np.sqrt(np.maximum(disc, 0.0))
    t = (-b - root) / (2.0 * a)
    hit = (disc >= 0) & (t > _T_MIN)
    t = np.where(hit, t, np.inf)
    p = lo + np.where(hit, t, 0.0)[:, None] * ld
    n = p / radii
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), _EPS)
    return t, _to_world_normal(n, c, s)


def hit_frustums(
    o: np.ndarray,
    d: np.ndarray,
    base: np.ndarray,
    height: np.ndarray,
    r0: np.ndarray,
    r1: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertical truncated cones (cylinders when r0 == r1, cones when r1 == 0), side surface only.

    ``base`` (P,3) is the centre of the bottom circle, ``height`` (P,), radius ``r0`` at the bottom and ``r1``
    at the top. Rays solve (x-cx)^2 + (y-cy)^2 = (r0 + k (z - z0))^2 with k = (r1 - r0) / height.
    """
    k = (r1 - r0) / height
    px = o[:, 0] - base[:, 0]
    py = o[:, 1] - base[:, 1]
    q = r0 + k * (o[:, 2] - base[:, 2])
    qd = k * d[:, 2]
    a = d[:, 0] ** 2 + d[:, 1] ** 2 - qd * qd
    b = 2.0 * (px * d[:, 0] + py * d[:, 1] - q * qd)
    cc = px * px + py * py - q * q
    disc = b * b - 4.0 * a * cc
    a_safe = np.where(np.abs(a) < _EPS, _EPS, a)
    root = np.sqrt(np.maximum(disc, 0.0))
    t = (-b - root) / (2.0 * a_safe)
    z = o[:, 2] + t * d[:, 2] - base[:, 2]
    hit = (disc >= 0) & (a > _EPS) & (t > _T_MIN) & (z >= 0) & (z <= height) & (q + qd * t >= 0)
    t = np.where(hit, t, np.inf)
    tt = np.where(hit, t, 0.0)
    hx = px + tt * d[:, 0]
    hy = py + tt * d[:, 1]
    rad = np.maximum(np.hypot(hx, hy), _EPS)
    n = np.stack([hx / rad, hy / rad, -k * np.ones_like(rad)], 1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return t, n
