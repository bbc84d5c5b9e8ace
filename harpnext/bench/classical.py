"""The classical pre-processing workflow the paper compares against (Fig. 2, left): CPU numpy.

Used only by the benchmark: it computes the same network inputs as ``harpnext.model.preprocess`` on the
host, and the inputs are then transferred to the device.
"""

from __future__ import annotations

import numpy as np

from harpnext.presets import Preset


def classical_preprocess(points: np.ndarray, preset: Preset) -> dict[str, np.ndarray]:
    """Depth, projection, pixel index and cluster offsets of one scan with numpy on the CPU."""
    xyz = points[:, :3].astype(np.float32)
    depth = np.linalg.norm(xyz, axis=1)
    yaw = -np.arctan2(xyz[:, 1], xyz[:, 0])
    pitch = np.arcsin(xyz[:, 2] / depth)
    fov = abs(preset.fov_up) + abs(preset.fov_down)
    cols = np.clip(np.floor(0.5 * (yaw / np.pi + 1.0) * preset.width), 0, preset.width - 1).astype(np.int64)
    rows = np.clip(
        np.floor((1.0 - (pitch + abs(preset.fov_down)) / fov) * preset.height), 0, preset.height - 1
    ).astype(np.int64)
    pixel = rows * preset.width + cols
    count = np.bincount(pixel, minlength=preset.height * preset.width)
    mean = np.stack([np.bincount(pixel, weights=xyz[:, k], minlength=count.size) for k in range(3)], axis=1)
    mean = (mean[pixel] / count[pixel, None]).astype(np.float32)
    features = np.concatenate([points[:, :4], depth[:, None], xyz - mean], axis=1).astype(np.float32)
    return {"features": features, "rows": rows, "cols": cols, "pixel": pixel, "pixel_count": count}
