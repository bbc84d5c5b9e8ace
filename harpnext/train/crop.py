"""Training on a window of the range image: a random slice of ``columns`` columns of each scan.

The network is fully convolutional, so it trains on a narrower image with the same weights; a step
then costs about ``columns / width`` of a whole scan's (every layer runs on fewer pixels and fewer
points). Two halves, both exact about the geometry the network sees at inference:

- :func:`crop_scan` (numpy, per training sample): rotates the scan about z by a random angle and
  keeps the points that project into columns ``0 .. columns - 1`` of the preset's image, so the window
  is a random one of every heading, columns wrapped;
- :func:`crop_batch` (torch, after ``preprocess``): the batch as a ``columns``-wide image; pixel
  indices and counts are recomputed, projection and features are those of the full image.
"""

from __future__ import annotations

import numpy as np
import torch

from harpnext.errors import InputError
from harpnext.model.preprocess import PointBatch
from harpnext.presets import Preset
from harpnext.train.augment import project, rotate_z


def check_columns(columns: int, preset: Preset) -> None:
    """``columns`` must be a positive multiple of the network's total stride, at most the width."""
    stride = int(np.prod(preset.strides))
    if not 0 < columns <= preset.width or columns % stride:
        raise InputError(
            f"crop of {columns} columns: must be a multiple of {stride} between {stride} and {preset.width}"
        )


def crop_scan(
    points: np.ndarray,
    labels: np.ndarray,
    original: np.ndarray,
    rng: np.random.Generator,
    columns: int,
    preset: Preset,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of a random ``columns``-wide window, rotated to start at column 0, with their
    labels and ``original`` flags."""
    rotated, _ = rotate_z(points, labels, rng)
    _, cols = project(rotated, preset.height, preset.width, preset.fov_up, preset.fov_down)
    keep = cols < columns
    return rotated[keep], labels[keep], original[keep]


def crop_batch(pb: PointBatch, columns: int) -> PointBatch:
    """``pb`` (points of :func:`crop_scan`, projected on the full width) as a ``columns``-wide image.

    A point that the torch projection puts one column past the window (float rounding at the
    window's edge) is counted in the window's last column."""
    cols = pb.cols.clamp(max=columns - 1)
    pixel = (pb.batch * pb.height + pb.rows) * columns + cols
    real = pixel[: pb.num_real]
    count = torch.bincount(real, minlength=pb.batch_size * pb.height * columns)
    return PointBatch(
        points=pb.points,
        batch=pb.batch,
        rows=pb.rows,
        cols=cols,
        pixel=pixel,
        pixel_count=count,
        features=pb.features,
        batch_size=pb.batch_size,
        height=pb.height,
        width=columns,
        num_points=pb.num_points,
    )
