"""Point <-> pixel feature maps with native torch scatter/gather (no torch_scatter, no sparse tensors).

Pixel maps are (B, C, H, W) tensors; points index them with the linear pixel index of
``PointBatch.pixel_at_stride``. Empty pixels read as zero.
"""

from __future__ import annotations

import torch


def points_to_pixels(
    features: torch.Tensor, pixel: torch.Tensor, batch_size: int, height: int, width: int
) -> torch.Tensor:
    """Per-pixel max of point features -> (B, C, H, W), zero where no point falls."""
    n, c = features.shape
    flat = features.new_zeros(batch_size * height * width, c)
    flat = flat.scatter_reduce(
        0, pixel.unsqueeze(1).expand(n, c), features, reduce="amax", include_self=False
    )
    return flat.view(batch_size, height, width, c).permute(0, 3, 1, 2)


def pixels_to_points(pixels: torch.Tensor, pixel: torch.Tensor) -> torch.Tensor:
    """Gather a (B, C, H, W) map at each point's linear pixel index -> (N, C).

    ``index_select`` (backward: index_add) rather than advanced indexing, whose backward is not
    deterministic on the CPU.
    """
    b, c, h, w = pixels.shape
    return pixels.permute(0, 2, 3, 1).reshape(b * h * w, c).index_select(0, pixel)
