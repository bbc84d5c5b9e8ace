"""Two-scan training mixes: FrustumMix, PolarMix, instance copy and instance CutMix.

Each takes the scan being augmented (points (N, 4) float32, labels (N,) uint8) and a second scan,
and returns new (points, labels) with ``labels[i]`` the label of ``points[i]``. Class arguments are
class ids of the label set (mapped ids, 255 = ignore). The schema has no instance ids, so an
"instance" of a class is approximated by the points of that class falling in one cell of a 2 m
ground grid.
"""

from __future__ import annotations

import math

import numpy as np


def _yaw(points: np.ndarray) -> np.ndarray:
    return np.arctan2(points[:, 1], points[:, 0])


def _pitch(points: np.ndarray) -> np.ndarray:
    depth = np.maximum(np.linalg.norm(points[:, :3], axis=1), 1e-9)
    return np.arcsin(np.clip(points[:, 2] / depth, -1.0, 1.0))


def _in_sector(yaw: np.ndarray, start: float, span: float) -> np.ndarray:
    return np.mod(yaw - start, 2 * math.pi) < span


def yaw_swap(
    points: np.ndarray,
    labels: np.ndarray,
    other: np.ndarray,
    other_labels: np.ndarray,
    start: float,
    span: float = math.pi,
) -> tuple[np.ndarray, np.ndarray]:
    """Replace the points of the azimuth sector [start, start + span) by the other scan's."""
    mine = ~_in_sector(_yaw(points), start, span)
    theirs = _in_sector(_yaw(other), start, span)
    return (
        np.concatenate([points[mine], other[theirs]]),
        np.concatenate([labels[mine], other_labels[theirs]]),
    )


def frustum_mix(
    points: np.ndarray,
    labels: np.ndarray,
    other: np.ndarray,
    other_labels: np.ndarray,
    rng: np.random.Generator,
    areas: tuple[int, ...] = (3, 4, 5, 6),
    fov_up: float = math.radians(10.0),
    fov_down: float = math.radians(-30.0),
) -> tuple[np.ndarray, np.ndarray]:
    """FrustumMix (FRNet): with probability 1/2 swap alternate pitch bands (rows of the range image),
    else swap a 180 degree block of columns (azimuth), with the other scan.

    Pitch bands split [fov_down, fov_up] into k equal bands, k drawn from ``areas``; the odd bands come
    from the other scan. Points outside the field of view belong to the nearest band.
    """
    if rng.random() < 0.5:
        k = int(rng.choice(np.asarray(areas)))
        edges = np.linspace(fov_down, fov_up, k + 1)[1:-1]
        band_mine = np.searchsorted(edges, _pitch(points))
        band_theirs = np.searchsorted(edges, _pitch(other))
        mine, theirs = band_mine % 2 == 0, band_theirs % 2 == 1
        return (
            np.concatenate([points[mine], other[theirs]]),
            np.concatenate([labels[mine], other_labels[theirs]]),
        )
    return yaw_swap(points, labels, other, other_labels, rng.uniform(-math.pi, math.pi), math.pi)


def _rotate_z(points: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = points.copy()
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out


def instance_copy(
    points: np.ndarray,
    labels: np.ndarray,
    other: np.ndarray,
    other_labels: np.ndarray,
    rng: np.random.Generator,
    classes: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Instance copy (FRNet): add the other scan's points of the given (rare) classes, in place."""
    take = np.isin(other_labels, classes)
    return np.concatenate([points, other[take]]), np.concatenate([labels, other_labels[take]])


def polarmix(
    points: np.ndarray,
    labels: np.ndarray,
    other: np.ndarray,
    other_labels: np.ndarray,
    rng: np.random.Generator,
    classes: np.ndarray,
    swap_prob: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """PolarMix (Xiao et al., 2022): scene-level swap of a random azimuth sector (with ``swap_prob``),
    then instance-level rotate-pasting: the other scan's points of ``classes`` pasted as they are and
    as two copies rotated about z by random angles in (0, 2pi/3) and (4pi/3, 2pi)."""
    pts, lab = points, labels
    if rng.random() < swap_prob:
        start = rng.uniform(-math.pi, math.pi)
        span = rng.uniform(0.25, 1.0) * math.pi
        pts, lab = yaw_swap(pts, lab, other, other_labels, start, span)
    take = np.isin(other_labels, classes)
    inst, inst_lab = other[take], other_labels[take]
    if len(inst) == 0:
        return pts, lab
    angles = (rng.random() * math.pi * 2 / 3, (rng.random() + 2) * math.pi * 2 / 3)
    copies = [inst] + [_rotate_z(inst, a) for a in angles]
    return (
        np.concatenate([pts, *copies]).astype(points.dtype, copy=False),
        np.concatenate([lab] + [inst_lab] * len(copies)),
    )


def grid_instances(
    points: np.ndarray, labels: np.ndarray, classes: np.ndarray, cell: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group the points of ``classes`` into pseudo-instances (one per class and ground-grid cell).

    Returns the indices of those points, their instance id (0..K-1) and each instance's class.
    """
    idx = np.flatnonzero(np.isin(labels, classes))
    if len(idx) == 0:
        return idx, idx, idx
    cells = np.floor(points[idx, :2] / cell).astype(np.int64)
    keys = np.stack([labels[idx].astype(np.int64), cells[:, 0], cells[:, 1]], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    return idx, inverse.reshape(-1), uniq[:, 0]


def _choose_instances(inst_class: np.ndarray, rng: np.random.Generator, max_instances: int) -> np.ndarray:
    """A (K,) mask of the instances kept: a random ``max_instances`` of each class, classes in order."""
    chosen = []
    for c in np.unique(inst_class):  # at most a handful of classes
        ids = np.flatnonzero(inst_class == c)
        chosen.append(rng.permutation(ids)[:max_instances])
    selected = np.zeros(len(inst_class), dtype=bool)
    selected[np.concatenate(chosen)] = True
    return selected


def _instance_frames(pts: np.ndarray, inst: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each of the ``k`` instances' ground-plane centre (K, 2) and lowest height (K,)."""
    count = np.bincount(inst, minlength=k).astype(np.float64)
    centre = (
        np.stack([np.bincount(inst, pts[:, d], minlength=k) for d in range(2)], axis=1)
        / np.maximum(count, 1)[:, None]
    )
    zmin = np.full(k, np.inf)
    np.minimum.at(zmin, inst, pts[:, 2])
    return centre, zmin


def _place_instances(
    pts: np.ndarray,
    inst: np.ndarray,
    frames: tuple[np.ndarray, np.ndarray],
    moves: tuple[np.ndarray, np.ndarray, np.ndarray],
    target: np.ndarray,
) -> np.ndarray:
    """The points of every instance flipped, rotated about and rescaled from its centre (``moves``:
    per-instance angle, flip sign, scale factor), then moved so that the centre lies over ``target``
    and the lowest point at its height."""
    centre, zmin = frames
    angle, flip, factor = moves
    local = pts[:, :2] - centre[inst]
    local[:, 1] *= flip[inst]
    c, s = np.cos(angle[inst]), np.sin(angle[inst])
    rot = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], axis=1)
    out = pts.copy()
    out[:, :2] = rot * factor[inst, None] + target[inst, :2]
    out[:, 2] = (pts[:, 2] - zmin[inst]) * factor[inst] + target[inst, 2]
    return out


def instance_cutmix(
    points: np.ndarray,
    labels: np.ndarray,
    other: np.ndarray,
    other_labels: np.ndarray,
    rng: np.random.Generator,
    classes: np.ndarray,
    surface: np.ndarray,
    max_instances: int = 40,
    scale: tuple[float, float] = (0.9, 1.1),
) -> tuple[np.ndarray, np.ndarray]:
    """Instance CutMix of rare classes (WaffleIron / 2DPASS style), placed on road, parking, sidewalk.

    Up to ``max_instances`` instances per class are drawn from the other scan, each rotated about its
    own centre, randomly flipped and rescaled, then moved so that its centre sits over a random point
    of the ``surface`` classes of this scan and its lowest point rests on that point's height.
    """
    ground = np.flatnonzero(np.isin(labels, surface))
    idx, inst, inst_class = grid_instances(other, other_labels, classes)
    if len(ground) == 0 or len(idx) == 0:
        return points, labels
    keep = _choose_instances(inst_class, rng, max_instances)[inst]
    idx, inst = idx[keep], inst[keep]
    pts = other[idx].astype(np.float64)
    k = len(inst_class)
    frames = _instance_frames(pts, inst, k)
    angle = rng.uniform(-math.pi, math.pi, k)
    flip = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    factor = rng.uniform(scale[0], scale[1], k)
    target = points[rng.choice(ground, size=k)].astype(np.float64)
    out = _place_instances(pts, inst, frames, (angle, flip, factor), target)
    return (np.concatenate([points, out.astype(points.dtype)]), np.concatenate([labels, other_labels[idx]]))
