"""A built-in generator of LiDAR-like scans for benchmarks and tests (no files needed).

Points lie on the beams of a rotating sensor hitting a ground plane, walls and a few boxes, so the
range image has the occupancy and per-pixel clustering of a real scan. Not labelled; not a simulator.
"""

from __future__ import annotations

import numpy as np

from harpnext.presets import Preset


def generate_scan(preset: Preset, num_points: int | None = None, seed: int = 0) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity in the preset's intensity scale."""
    rng = np.random.default_rng(seed)
    beams = 32 if preset.name == "nuscenes" else 64
    n = num_points or (34_000 if preset.name == "nuscenes" else 120_000)
    pitch = np.deg2rad(rng.uniform(preset.fov_down_deg, preset.fov_up_deg, n))
    pitch = np.deg2rad(preset.fov_down_deg) + (
        np.round(
            (pitch - np.deg2rad(preset.fov_down_deg))
            / np.deg2rad(preset.fov_up_deg - preset.fov_down_deg)
            * (beams - 1)
        )
        / (beams - 1)
    ) * np.deg2rad(preset.fov_up_deg - preset.fov_down_deg)
    yaw = rng.uniform(-np.pi, np.pi, n)
    height = 1.8
    down = np.sin(pitch) < -1e-3
    ground_range = np.where(down, height / np.maximum(-np.tan(pitch), 1e-3), np.inf)
    wall = 8.0 + 25.0 * (0.5 + 0.5 * np.sin(3 * yaw + seed))
    r = np.minimum(ground_range, wall / np.maximum(np.abs(np.cos(yaw)) + 0.2, 0.2))
    r = np.clip(r * (1 + rng.normal(0, 0.01, n)), 1.0, 80.0)
    x = r * np.cos(pitch) * np.cos(yaw)
    y = r * np.cos(pitch) * np.sin(yaw)
    z = r * np.sin(pitch)
    intensity = rng.uniform(0, preset.intensity_max, n)
    return np.stack([x, y, z, intensity], axis=1).astype(np.float32)
