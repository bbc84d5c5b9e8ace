"""Training augmentations of one scan: functions ``(points, labels, rng) -> (points, labels)``.

``points`` is (N, 4) float32 x, y, z, intensity; ``labels`` (N,) uint8 class ids (255 = ignore).
Every function returns new arrays and keeps ``labels[i]`` the label of ``points[i]``. Two-scan mixes
live in ``harpnext.train.mixing``; ``AugmentConfig`` + ``augment_scan`` apply all of them, each with its own
probability (the official code returns after the first configured augmentation).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.presets import Preset, get_preset
from harpnext.train import mixing

IGNORE = 255


# ----------------------------------------------------------------------------- geometry of one scan
def rotate_z(
    points: np.ndarray, labels: np.ndarray, rng: np.random.Generator, max_angle: float = math.pi
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate about the sensor's z axis by a uniform angle in [-max_angle, max_angle]."""
    a = rng.uniform(-max_angle, max_angle)
    c, s = math.cos(a), math.sin(a)
    out = points.copy()
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out, labels.copy()


def _mirror(points: np.ndarray, labels: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Copies of both with coordinate ``axis`` (0 = x, 1 = y) negated."""
    out = points.copy()
    out[:, axis] = -out[:, axis]
    return out, labels.copy()


def flip_x(
    points: np.ndarray, labels: np.ndarray, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mirror along the x axis (x -> -x)."""
    return _mirror(points, labels, 0)


def flip_y(
    points: np.ndarray, labels: np.ndarray, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mirror along the y axis (y -> -y)."""
    return _mirror(points, labels, 1)


def random_scale(
    points: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator,
    low: float = 0.95,
    high: float = 1.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Scale x, y, z by one factor drawn uniformly in [low, high]."""
    out = points.copy()
    out[:, :3] *= np.float32(rng.uniform(low, high))
    return out, labels.copy()


def translate_jitter(
    points: np.ndarray, labels: np.ndarray, rng: np.random.Generator, std: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Shift the whole scan by a normal offset (metres, per axis)."""
    out = points.copy()
    out[:, :3] += rng.normal(0.0, std, 3).astype(np.float32)
    return out, labels.copy()


def random_keep(
    points: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator,
    low: float = 0.9,
    high: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Keep a random fraction in [low, high] of the points, in their original order."""
    n = len(points)
    k = round(rng.uniform(low, high) * n)
    keep = np.sort(rng.choice(n, size=k, replace=False)) if k < n else np.arange(n)
    return points[keep], labels[keep]


# ----------------------------------------------------------------------------- range interpolation
def project(
    points: np.ndarray, height: int, width: int, fov_up: float, fov_down: float
) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) int64 of each point in an H x W range image (the model's projection, in numpy)."""
    xyz = points[:, :3].astype(np.float64)
    depth = np.maximum(np.linalg.norm(xyz, axis=1), 1e-9)
    yaw = -np.arctan2(xyz[:, 1], xyz[:, 0])
    pitch = np.arcsin(np.clip(xyz[:, 2] / depth, -1.0, 1.0))
    fov = abs(fov_up) + abs(fov_down)
    cols = np.clip(np.floor(0.5 * (yaw / math.pi + 1.0) * width), 0, width - 1).astype(np.int64)
    rows = np.clip(np.floor((1.0 - (pitch + abs(fov_down)) / fov) * height), 0, height - 1).astype(np.int64)
    return rows, cols


def range_interpolation(
    points: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator | None = None,
    *,
    height: int = 32,
    width: int = 1920,
    fov_up: float = math.radians(10.0),
    fov_down: float = math.radians(-30.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Fill empty range-image pixels whose left and right neighbours are both occupied.

    On an H x ``width`` grid (the preset's interpolation width), each pixel keeps its nearest point.
    An empty pixel between two occupied ones in its row gets a new point, the mean of those two
    (x, y, z, intensity); its label is theirs if they agree, else 255 (ignore, in class space).
    New points are APPENDED: ``points[:len(input)]`` are the input, unchanged, so callers can tell
    interpolated points apart and never score them.
    """
    n = len(points)
    if n == 0:
        return points.copy(), labels.copy()
    rows, cols = project(points, height, width, fov_up, fov_down)
    pix = rows * width + cols
    depth = np.linalg.norm(points[:, :3], axis=1)
    order = np.lexsort((np.arange(n), depth, pix))  # by pixel, then depth, then index
    first = np.ones(n, dtype=bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    grid: np.ndarray = np.full(height * width, -1, dtype=np.int64)
    grid[pix[order][first]] = order[first]
    grid = grid.reshape(height, width)
    left, centre, right = grid[:, :-2], grid[:, 1:-1], grid[:, 2:]
    fill = (centre < 0) & (left >= 0) & (right >= 0)
    li, ri = left[fill], right[fill]
    new_points = ((points[li].astype(np.float64) + points[ri]) * 0.5).astype(points.dtype)
    new_labels = np.where(labels[li] == labels[ri], labels[li], IGNORE).astype(labels.dtype)
    return np.concatenate([points, new_points]), np.concatenate([labels, new_labels])


# ----------------------------------------------------------------------------- the configured pipeline
NUSCENES_RARE = (
    "bicycle",
    "bus",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
)
KITTI_RARE = ("bicycle", "motorcycle", "person", "bicyclist")
KITTI_INSTANCE = (
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
)
KITTI_SURFACE = ("road", "parking", "sidewalk")


@dataclass
class AugmentConfig:
    """Probability of each augmentation (0 disables it) and its parameters.

    Class lists hold class NAMES of the preset's label set; they are mapped to class ids (never
    compared with raw dataset ids, unlike the official code).
    """

    rotate: float = 1.0
    flip_x: float = 0.5
    flip_y: float = 0.5
    scale: float = 1.0
    scale_range: tuple[float, float] = (0.95, 1.05)
    translate: float = 1.0
    translate_std: float = 0.1
    keep: float = 1.0
    keep_range: tuple[float, float] = (0.9, 1.0)
    frustum_mix: float = 0.5
    frustum_areas: tuple[int, ...] = (3, 4, 5, 6)
    instance_copy: float = 0.5
    instance_copy_classes: tuple[str, ...] = NUSCENES_RARE
    range_interp: float = 1.0
    polarmix: float = 0.0
    polarmix_classes: tuple[str, ...] = KITTI_INSTANCE
    cutmix: float = 0.0
    cutmix_classes: tuple[str, ...] = KITTI_RARE
    cutmix_surface: tuple[str, ...] = KITTI_SURFACE
    cutmix_max_instances: int = 40
    extra: dict = field(default_factory=dict)

    @classmethod
    def for_preset(cls, preset: str | Preset) -> AugmentConfig:
        """The paper's augmentations for a preset (PolarMix and instance CutMix on SemanticKITTI only)."""
        p = get_preset(preset)
        if p.name == "semantickitti":
            return cls(instance_copy_classes=KITTI_RARE, polarmix=0.5, cutmix=0.5)
        return cls()

    @classmethod
    def none(cls) -> AugmentConfig:
        """Every probability 0 (evaluation, or tests)."""
        return cls(
            rotate=0,
            flip_x=0,
            flip_y=0,
            scale=0,
            translate=0,
            keep=0,
            frustum_mix=0,
            instance_copy=0,
            range_interp=0,
            polarmix=0,
            cutmix=0,
        )

    def to_dict(self) -> dict:
        return asdict(self)


def _ids(names: tuple[str, ...], class_names: tuple[str, ...]) -> np.ndarray:
    missing = [n for n in names if n not in class_names]
    if missing:
        raise ValueError(f"augmentation classes not in the label set: {', '.join(missing)}")
    return np.array([class_names.index(n) for n in names], dtype=np.int64)


def _hit(rng: np.random.Generator, prob: float) -> bool:
    """Whether an augmentation of probability ``prob`` runs; draws from ``rng`` only when ``prob > 0``."""
    return prob > 0 and rng.random() < prob


def _mix_with(
    pts: np.ndarray,
    lab: np.ndarray,
    other: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
    config: AugmentConfig,
    preset: Preset,
) -> tuple[np.ndarray, np.ndarray]:
    """The two-scan mixes in order: FrustumMix, PolarMix, instance CutMix, instance copy."""
    names = get_labelset(preset.labelset).class_names
    op, ol = other[0].astype(np.float32, copy=False), other[1].astype(np.uint8, copy=False)
    if _hit(rng, config.frustum_mix):
        pts, lab = mixing.frustum_mix(
            pts, lab, op, ol, rng, areas=config.frustum_areas, fov_up=preset.fov_up, fov_down=preset.fov_down
        )
    if _hit(rng, config.polarmix):
        pts, lab = mixing.polarmix(pts, lab, op, ol, rng, classes=_ids(config.polarmix_classes, names))
    if _hit(rng, config.cutmix):
        pts, lab = mixing.instance_cutmix(
            pts,
            lab,
            op,
            ol,
            rng,
            classes=_ids(config.cutmix_classes, names),
            surface=_ids(config.cutmix_surface, names),
            max_instances=config.cutmix_max_instances,
        )
    if _hit(rng, config.instance_copy):
        pts, lab = mixing.instance_copy(
            pts, lab, op, ol, rng, classes=_ids(config.instance_copy_classes, names)
        )
    return pts, lab


def _reshape(
    pts: np.ndarray, lab: np.ndarray, rng: np.random.Generator, config: AugmentConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The one-scan changes in order: rotation, flips, scale, translation, random keep."""
    if _hit(rng, config.rotate):
        pts, lab = rotate_z(pts, lab, rng)
    if _hit(rng, config.flip_x):
        pts, lab = flip_x(pts, lab, rng)
    if _hit(rng, config.flip_y):
        pts, lab = flip_y(pts, lab, rng)
    if _hit(rng, config.scale):
        pts, lab = random_scale(pts, lab, rng, *config.scale_range)
    if _hit(rng, config.translate):
        pts, lab = translate_jitter(pts, lab, rng, config.translate_std)
    if _hit(rng, config.keep):
        pts, lab = random_keep(pts, lab, rng, *config.keep_range)
    return pts, lab


def augment_scan(
    points: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator,
    config: AugmentConfig,
    preset: str | Preset,
    other: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply every configured augmentation with its own probability, in a fixed order.

    Order: mixes with ``other`` (FrustumMix, PolarMix, instance CutMix, instance copy), then rotation,
    flips, scale, translation, random keep, and range interpolation last. Returns points, labels and
    ``original`` (bool, False for interpolated points, which must never be scored). Points that end
    non-finite or at zero depth are dropped.
    """
    p = get_preset(preset)
    pts, lab = points.astype(np.float32, copy=False), labels.astype(np.uint8, copy=False)
    if other is not None and len(other[0]):
        pts, lab = _mix_with(pts, lab, other, rng, config, p)
    pts, lab = _reshape(pts, lab, rng, config)
    n_original = len(pts)
    if _hit(rng, config.range_interp):
        pts, lab = range_interpolation(
            pts, lab, rng, height=p.height, width=p.interp_width, fov_up=p.fov_up, fov_down=p.fov_down
        )
    original = np.arange(len(pts)) < n_original
    good = np.isfinite(pts).all(axis=1) & (np.linalg.norm(pts[:, :3], axis=1) > 1e-6)
    if not good.all():
        pts, lab, original = pts[good], lab[good], original[good]
    return pts, lab, original
