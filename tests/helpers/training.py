"""Small synthetic scans and datasets for the training tests (made here, nothing downloaded)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.presets import NUSCENES, SEMANTICKITTI

NAMES = get_labelset("nuscenes16").class_names
CAR, DRIVEABLE, SIDEWALK, MANMADE, VEGETATION = (
    NAMES.index(n) for n in ("car", "driveable_surface", "sidewalk", "manmade", "vegetation")
)

#: the nuScenes network on a small range image, so a CPU test trains in seconds
TINY_PRESET = replace(NUSCENES, height=16, width=96, interp_width=192)

#: every width and the range image shrunk further (8 x 32 pixels, 8 channels): a network that runs in
#: milliseconds, and compiles in seconds, for tests of the code around it (still named "nuscenes")
MICRO_SIZES = {
    "height": 8,
    "width": 32,
    "interp_width": 64,
    "channels": 8,
    "encoder_channels": (8, 8, 8, 8),
    "stem_channels": (8, 8, 8),
    "head_channels": (8, 8, 8, 8),
    "pixel_channels": 4,
    "se_reduction": 2,
}
MICRO_PRESET = replace(TINY_PRESET, **MICRO_SIZES)
#: the SemanticKITTI network shrunk the same way (still named "semantickitti", 19 classes)
MICRO_KITTI_PRESET = replace(SEMANTICKITTI, **MICRO_SIZES)


def ring_scan(
    rng: np.random.Generator,
    beams: int = 32,
    columns: int = 360,
    num_classes: int = 16,
    fov_up: float = 10.0,
    fov_down: float = -30.0,
    radius: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A spinning-LiDAR-like scan: points on a cylinder, label by azimuth sector; intensity = label.

    Encoding the label in the intensity lets a test check that labels stay with their points.
    """
    pitch = np.radians(np.linspace(fov_down + 0.5, fov_up - 0.5, beams))
    yaw = np.linspace(-math.pi, math.pi, columns, endpoint=False) + 1e-3
    p, y = np.meshgrid(pitch, yaw, indexing="ij")
    r = radius * (1 + 0.1 * rng.random(p.shape))
    xyz = np.stack([r * np.cos(p) * np.cos(y), r * np.cos(p) * np.sin(y), r * np.sin(p)], axis=-1).reshape(
        -1, 3
    )
    sector = np.floor((y.reshape(-1) + math.pi) / (2 * math.pi) * num_classes).astype(np.int64) % num_classes
    labels = sector.astype(np.uint8)
    points = np.concatenate([xyz, labels[:, None].astype(np.float64)], axis=1).astype(np.float32)
    return points, labels


def aligned(points: np.ndarray, labels: np.ndarray) -> bool:
    """Labels still match the label encoded in each point's intensity (255 points skipped)."""
    known = labels != 255
    return bool(np.all(np.rint(points[known, 3]).astype(np.int64) == labels[known]))


def street_scan(
    rng: np.random.Generator, beams: int = 16, columns: int = 240
) -> tuple[np.ndarray, np.ndarray]:
    """A labelled street by ray casting: road, sidewalk, building walls, trees above them, cars.

    Classes follow from geometry (height, horizontal distance, what the ray hits first), so a
    network can learn them; positions vary with ``rng``.
    """
    h = 1.8
    pitch = np.radians(np.linspace(-30.0, 10.0, beams))[:, None]
    yaw = (np.linspace(-math.pi, math.pi, columns, endpoint=False) + rng.uniform(0, 0.02))[None, :]
    pitch, yaw = np.broadcast_arrays(pitch, yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    r_ground = np.where(sp < -1e-3, h / np.maximum(-sp, 1e-3), np.inf)
    wall_r = 11.0 + 4.0 * np.sin(2 * yaw + rng.uniform(0, 6.28)) + rng.uniform(-1, 1)
    r_wall = wall_r / cp
    r_car = np.full(pitch.shape, np.inf)
    for _ in range(4):  # a few cars: angular boxes at a distance
        a, dist = rng.uniform(-math.pi, math.pi), rng.uniform(4.0, 8.0)
        half = math.atan2(2.0, dist)
        inside = np.abs(np.angle(np.exp(1j * (yaw - a)))) < half
        z_hit = dist * np.tan(pitch)
        hit = inside & (z_hit > -h) & (z_hit < -h + 1.5)
        r_car = np.where(hit, np.minimum(r_car, dist / cp), r_car)
    r = np.minimum(np.minimum(r_ground, r_wall), r_car)
    keep = np.isfinite(r) & (r < 60)
    x, y, z = r * cp * np.cos(yaw), r * cp * np.sin(yaw), r * sp
    horizontal = r * cp
    labels = np.where(
        r == r_car,
        CAR,
        np.where(
            r == r_wall,
            np.where(z > 2.0, VEGETATION, MANMADE),
            np.where(horizontal < 7.0, DRIVEABLE, SIDEWALK),
        ),
    )
    intensity = np.select([labels == CAR, labels == MANMADE, labels == VEGETATION], [180.0, 60.0, 30.0], 10.0)
    intensity = intensity + rng.normal(0, 5, intensity.shape)
    pts = np.stack([x, y, z, np.clip(intensity, 0, 255)], axis=-1)[keep].astype(np.float32)
    pts[:, :3] += rng.normal(0, 0.02, (len(pts), 3)).astype(np.float32)
    return pts, labels[keep].astype(np.uint8)


def write_street_dataset(root: Path, train: int = 4, val: int = 2, seed: int = 0, **kw) -> Path:
    """A tiny dataset in the scan schema: ``train`` + ``val`` street scans."""
    from harpnext.data import DatasetWriter

    rng = np.random.default_rng(seed)
    w = DatasetWriter(root, labelset="nuscenes16", dataset="tiny-street")
    for split, n in (("train", train), ("val", val)):
        if n == 0:
            continue
        with w.sequence(split=split, sequence=f"{split}-000") as seq:
            for i in range(n):
                pts, lab = street_scan(rng, **kw)
                seq.add(
                    frame_index=i,
                    timestamp_ns=i * 100_000_000,
                    frame_id="lidar",
                    points=pts,
                    labels=lab,
                )
    w.finish()
    return root
