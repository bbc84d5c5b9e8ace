"""Vectorised ray casting of one revolution against a street.

Rays are laid out on the sensor's (ring, column) grid. For every primitive we bound the columns (azimuth)
and rings (elevation) it can cover as seen from the sensor, and expand those windows into a flat list of
(ray, primitive) pairs with ``np.repeat`` arithmetic; the pairs are intersected kind by kind
(:mod:`.primitives`) and the nearest hit per ray is kept by one lexsort. The ground is intersected
analytically for every ray. No Python loop runs over rays or over primitives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.synth.classes import TERRAIN
from pipeline.synth.primitives import hit_boxes, hit_ellipsoids, hit_frustums
from pipeline.synth.scene import BOX, ELLIPSOID, Primitives
from pipeline.synth.sensor import SensorModel
from pipeline.synth.world import Street


@dataclass(frozen=True)
class Hits:
    """The first surface along each ray of a revolution (R = beams * columns rays)."""

    t: np.ndarray  # (R,) distance, inf where nothing was hit
    label: np.ndarray  # (R,) uint8 class id (255 where nothing was hit)
    refl: np.ndarray  # (R,) float32 reflectivity
    cos: np.ndarray  # (R,) float32 |cos| of the incidence angle
    jitter: np.ndarray  # (R,) float32 extra range noise sigma of the surface


_Window = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # column start, count, ring start, count


def _footprint(
    p: Primitives, centers: np.ndarray, margin: float
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray]:
    """Per primitive: footprint corners (K, 4, 2) or circle radius, and the z extent (K, 2)."""
    if p.kind == BOX:
        c, s = np.cos(p.yaw), np.sin(p.yaw)
        hx, hy = p.size[:, 0] + margin, p.size[:, 1] + margin
        sx = np.array([1, 1, -1, -1])[None, :]
        sy = np.array([1, -1, -1, 1])[None, :]
        dx, dy = sx * hx[:, None], sy * hy[:, None]
        corners = np.stack(
            [
                centers[:, :1] + c[:, None] * dx - s[:, None] * dy,
                centers[:, 1:2] + s[:, None] * dx + c[:, None] * dy,
            ],
            -1,
        )
        z = np.stack([centers[:, 2] - p.size[:, 2], centers[:, 2] + p.size[:, 2]], 1)
        return corners, None, z
    if p.kind == ELLIPSOID:
        radius = np.maximum(p.size[:, 0], p.size[:, 1]) + margin
        z = np.stack([centers[:, 2] - p.size[:, 2], centers[:, 2] + p.size[:, 2]], 1)
        return None, radius, z
    radius = np.maximum(p.size[:, 0], p.size[:, 1]) + margin
    z = np.stack([centers[:, 2], centers[:, 2] + p.size[:, 2]], 1)
    return None, radius, z


_Extent = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]  # az lo, az hi, d min, d max, inside


def _box_extent(
    p: Primitives, corners: np.ndarray, rel: np.ndarray, az_c: np.ndarray, origin: np.ndarray, margin: float
) -> _Extent:
    """Azimuth range of the footprint's corners and horizontal distance range to the rotated rectangle, as
    seen from ``origin``; ``inside`` where the origin lies within the footprint."""
    crel = corners - origin[None, None, :2]
    caz = np.arctan2(crel[..., 1], crel[..., 0])
    dif = np.angle(np.exp(1j * (caz - az_c[:, None])))
    c, s = np.cos(p.yaw), np.sin(p.yaw)
    lx = c * -rel[:, 0] + s * -rel[:, 1]
    ly = -s * -rel[:, 0] + c * -rel[:, 1]
    hx, hy = p.size[:, 0] + margin, p.size[:, 1] + margin
    d_min = np.hypot(np.maximum(np.abs(lx) - hx, 0), np.maximum(np.abs(ly) - hy, 0))
    d_max = np.linalg.norm(crel, axis=-1).max(1)
    inside = (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    return az_c + dif.min(1), az_c + dif.max(1), d_min, d_max, inside


def _round_extent(radius: np.ndarray, dist: np.ndarray, az_c: np.ndarray) -> _Extent:
    """The same for a circular footprint of ``radius`` at horizontal distance ``dist``."""
    half = np.arcsin(np.clip(radius / np.maximum(dist, 1e-9), 0.0, 1.0))
    return az_c - half, az_c + half, np.maximum(dist - radius, 0.0), dist + radius, dist <= radius


def _windows(
    p: Primitives,
    centers: np.ndarray,
    origin: np.ndarray,
    yaw: float,
    sensor: SensorModel,
    margin: float,
    tilt: float = 0.0,
) -> _Window:
    """Column start, column count, ring start and ring count of every primitive's angular window."""
    corners, radius, z = _footprint(p, centers, margin)
    rel = centers[:, :2] - origin[None, :2]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    az_c = np.arctan2(rel[:, 1], rel[:, 0])
    if corners is not None:
        az_lo, az_hi, d_min, d_max, inside = _box_extent(p, corners, rel, az_c, origin, margin)
    else:
        assert radius is not None
        az_lo, az_hi, d_min, d_max, inside = _round_extent(radius, dist, az_c)
    dz_lo, dz_hi = z[:, 0] - origin[2], z[:, 1] - origin[2]
    el_hi = np.where(dz_hi >= 0, np.arctan2(dz_hi, np.maximum(d_min, 1e-9)), np.arctan2(dz_hi, d_max))
    el_lo = np.where(dz_lo <= 0, np.arctan2(dz_lo, np.maximum(d_min, 1e-9)), np.arctan2(dz_lo, d_max))
    el_hi = np.where(inside & (dz_hi >= 0), np.pi / 2, el_hi)
    el_lo = np.where(inside & (dz_lo <= 0), -np.pi / 2, el_lo)
    # sensor-frame azimuths -> columns (the column index decreases with azimuth)
    # a tilted sensor: widen by the tilt in elevation, and in azimuth by what it shifts at high elevations
    el_lo, el_hi = el_lo - tilt, el_hi + tilt
    az_pad = tilt * np.tan(np.minimum(np.maximum(np.abs(el_lo), np.abs(el_hi)), 1.2)) + 1e-9
    c_from = np.floor(sensor.column_of_azimuth(az_hi + az_pad - yaw)).astype(np.int64) - 1
    c_to = np.ceil(sensor.column_of_azimuth(az_lo - az_pad - yaw)).astype(np.int64) + 1
    n_col = np.where(inside, sensor.columns, np.minimum(c_to - c_from + 1, sensor.columns))
    c_from = np.where(inside, 0, c_from)
    el = sensor.elevations
    r_from = np.searchsorted(el, el_lo - 1e-6)
    r_to = np.searchsorted(el, el_hi + 1e-6, side="right")
    n_ring = np.maximum(r_to - r_from, 0)
    n_col = np.where(d_min > sensor.max_range, 0, n_col)
    return c_from, n_col, r_from, n_ring


def _pairs(
    c_from: np.ndarray, n_col: np.ndarray, r_from: np.ndarray, n_ring: np.ndarray, columns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Expand windows to flat (ray, primitive) index pairs; ray = ring * columns + column."""
    counts = n_col * n_ring
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    prim = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(total, dtype=np.int64) - starts[prim]
    nr = n_ring[prim]
    col = np.mod(c_from[prim] + local // nr, columns)
    ring = r_from[prim] + local % nr
    return ring * columns + col, prim


def passes_through(
    ray: np.ndarray, prim: np.ndarray, kind: int, porosity: np.ndarray, salt: int
) -> np.ndarray:
    """Which (ray, primitive) hits a porous surface lets through: a hash of ray, primitive uid and
    ``salt`` (the revolution), compared with the porosity, so it is deterministic and independent of
    the pair order."""
    h = (
        ray.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
        ^ (prim.astype(np.uint64) + np.uint64(kind << 40)) * np.uint64(0xC2B2AE3D27D4EB4F)
        ^ np.uint64(((salt & 0xFFFFFFFF) * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
    )
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    u = (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return u < porosity


@dataclass(frozen=True)
class _Revolution:
    """The rays of one revolution and what the culling needs to know about them."""

    sensor: SensorModel
    origins: np.ndarray  # (R, 3) per-ray sensor positions
    dirs: np.ndarray  # (R, 3) world-frame unit directions
    yaw: float  # sensor heading
    tilt: float  # angle between the sensor's z axis and the vertical
    t_world: float  # when moving objects are frozen
    salt: int  # which rays slip through porous surfaces
    mid: np.ndarray  # the mean ray origin, from which the angular windows are computed
    margin: float  # how much the windows widen for the sensor's travel during the revolution


@dataclass(frozen=True)
class _Candidates:
    """The (ray, primitive) pairs of one primitive table whose ray hits the primitive."""

    t: np.ndarray
    ray: np.ndarray
    label: np.ndarray
    refl: np.ndarray
    cos: np.ndarray
    jitter: np.ndarray


def _intersect(
    p: Primitives, o: np.ndarray, d: np.ndarray, centers: np.ndarray, prim: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance and normal of every pair's ray against its primitive of table ``p``."""
    if p.kind == BOX:
        return hit_boxes(o, d, centers, p.size[prim], p.yaw[prim])
    if p.kind == ELLIPSOID:
        return hit_ellipsoids(o, d, centers, p.size[prim], p.yaw[prim])
    return hit_frustums(o, d, centers, p.size[prim, 2], p.size[prim, 0], p.size[prim, 1])


def _table_hits(p: Primitives, rev: _Revolution) -> _Candidates | None:
    """The hits of the rays in each primitive's angular window (None where no window holds a ray); hits on
    porous surfaces that the ray slips through are dropped."""
    centers = p.centers_at(rev.t_world)
    sensor = rev.sensor
    ray, prim = _pairs(*_windows(p, centers, rev.mid, rev.yaw, sensor, rev.margin, rev.tilt), sensor.columns)
    if len(ray) == 0:
        return None
    d = rev.dirs[ray]
    t, n = _intersect(p, rev.origins[ray], d, centers[prim], prim)
    ok = np.isfinite(t)
    porous = ok & (p.porosity[prim] > 0)
    if porous.any():
        idx = np.flatnonzero(porous)
        ok[idx[passes_through(ray[idx], p.uid[prim[idx]], p.kind, p.porosity[prim[idx]], rev.salt)]] = False
    prim, ray, t = prim[ok], ray[ok], t[ok]
    cos = np.abs(np.einsum("ij,ij->i", n[ok], d[ok])).astype(np.float32)
    return _Candidates(t, ray, p.label[prim], p.refl[prim], cos, p.jitter[prim])


def cast(
    street: Street,
    sensor: SensorModel,
    origins: np.ndarray,
    yaw: float,
    t_world: float,
    salt: int = 0,
    rotation: np.ndarray | None = None,
) -> Hits:
    """Cast one revolution. ``origins`` (R,3) per-ray sensor positions (the ego moves during a turn),
    ``yaw`` the sensor heading, ``t_world`` the time at which moving objects are frozen for this
    revolution, ``salt`` picks which rays slip through porous surfaces (foliage, glass). ``rotation``
    (3x3 sensor -> world, default: the yaw alone) adds the body's pitch and roll; the angular windows
    widen by that tilt."""
    if rotation is None:
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    dirs = sensor.directions @ rotation.T
    tilt = float(np.arccos(np.clip(rotation[2, 2], -1.0, 1.0)))
    margin = float(np.linalg.norm(origins.max(0) - origins.min(0))) / 2 + 0.05
    rev = _Revolution(sensor, origins, dirs, yaw, tilt, t_world, salt, origins.mean(0), margin)
    found = [h for p in street.primitives if (h := _table_hits(p, rev)) is not None]
    n_rays = len(dirs)
    hits = Hits(
        t=street.ground.intersect(origins, dirs),
        label=np.full(n_rays, 255, np.uint8),
        refl=np.zeros(n_rays, np.float32),
        cos=np.abs(dirs[:, 2]).astype(np.float32),
        jitter=np.zeros(n_rays, np.float32),
    )
    on_ground = np.isfinite(hits.t)
    if found:
        on_ground[_keep_nearest(hits, found)] = False
    _texture_objects(hits, rev, np.flatnonzero(np.isfinite(hits.t) & ~on_ground))
    _shade_ground(hits, street, rev, np.flatnonzero(on_ground))
    return hits


def _keep_nearest(hits: Hits, found: list[_Candidates]) -> np.ndarray:
    """Write the nearest object hit of every ray into ``hits`` where it is closer than the ground hit
    already there; returns those rays."""
    t = np.concatenate([c.t for c in found])
    ray = np.concatenate([c.ray for c in found])
    order = np.lexsort((t, ray))
    ray_s = ray[order]
    first = order[np.r_[True, ray_s[1:] != ray_s[:-1]]] if len(order) else order
    r1 = ray[first]
    closer = t[first] < hits.t[r1]
    r1, first = r1[closer], first[closer]
    hits.t[r1] = t[first]
    hits.label[r1] = np.concatenate([c.label for c in found])[first]
    hits.refl[r1] = np.concatenate([c.refl for c in found])[first]
    hits.cos[r1] = np.concatenate([c.cos for c in found])[first]
    hits.jitter[r1] = np.concatenate([c.jitter for c in found])[first]
    return r1


def _texture_objects(hits: Hits, rev: _Revolution, obj_hit: np.ndarray) -> None:
    """Surface texture: reflectivity varies a little across every object (paint, grime, tiles)."""
    if not len(obj_hit):
        return
    p = rev.origins[obj_hit] + hits.t[obj_hit, None] * rev.dirs[obj_hit]
    hits.refl[obj_hit] *= (
        1.0 + 0.12 * np.sin(2.1 * p[:, 0] + 0.7 * p[:, 2]) * np.cos(1.7 * p[:, 1] - 1.3 * p[:, 2])
    ).astype(np.float32)


def _shade_ground(hits: Hits, street: Street, rev: _Revolution, g: np.ndarray) -> None:
    """Class and reflectivity of the ground hits ``g``; grass and soil are not flat to the centimetre."""
    if not len(g):
        return
    hx = rev.origins[g, 0] + hits.t[g] * rev.dirs[g, 0]
    hy = rev.origins[g, 1] + hits.t[g] * rev.dirs[g, 1]
    hits.label[g], hits.refl[g] = street.ground.shade(hx, hy)
    hits.jitter[g] = np.where(hits.label[g] == TERRAIN, 0.03, 0.0)
