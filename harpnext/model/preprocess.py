"""Device-side pre-processing (the paper's Fig. 2): raw points in, network inputs out.

Raw (x, y, z, intensity) of a whole batch travel to the device once, concatenated, with per-scan
sizes (offset batching, no padding). Depth, projection, pixel index and per-pixel cluster means are
computed there with torch only: no numpy and no host round trip.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from harpnext.model.projection import point_depth, spherical_projection
from harpnext.presets import Preset


@dataclass
class PointBatch:
    """Points of several scans concatenated, with the pixel of each and the encoder's input features."""

    points: torch.Tensor  # (N, 4) float32: x, y, z, intensity
    batch: torch.Tensor  # (N,) int64 scan index
    rows: torch.Tensor  # (N,) int64
    cols: torch.Tensor  # (N,) int64
    pixel: torch.Tensor  # (N,) int64 = (batch * H + row) * W + col
    pixel_count: torch.Tensor  # (B*H*W,) int64 number of points in each pixel
    features: torch.Tensor  # (N, 8): x, y, z, intensity, depth, xyz - pixel mean xyz
    batch_size: int
    height: int
    width: int

    def pixel_at_stride(self, stride: int) -> torch.Tensor:
        """Linear pixel index of every point in the range image downsampled by ``stride``."""
        if stride == 1:
            return self.pixel
        h, w = self.height // stride, self.width // stride
        return (self.batch * h + self.rows // stride) * w + self.cols // stride


def batch_index(sizes: torch.Tensor, device: torch.device | str) -> torch.Tensor:
    """Scan index of every point from the per-scan point counts."""
    sizes = torch.as_tensor(sizes, dtype=torch.long, device=device)
    return torch.repeat_interleave(torch.arange(sizes.numel(), device=device), sizes)


def preprocess(points: torch.Tensor, sizes: torch.Tensor | list[int], preset: Preset) -> PointBatch:
    """Project a concatenated batch of raw points and build the 8 per-point encoder inputs.

    ``points`` must be finite with non-zero depth; the Segmenter filters others out beforehand.
    """
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points must be (N, 4) x, y, z, intensity; got {tuple(points.shape)}")
    points = points[:, :4].float()
    device = points.device
    sizes_t = torch.as_tensor(sizes, dtype=torch.long)
    batch_size = int(sizes_t.numel())
    batch = batch_index(sizes_t, device)
    xyz = points[:, :3]
    depth = point_depth(xyz)
    rows, cols = spherical_projection(xyz, preset.height, preset.width, preset.fov_up, preset.fov_down, depth)
    h, w = preset.height, preset.width
    pixel = (batch * h + rows) * w + cols
    num_pixels = batch_size * h * w
    count = torch.bincount(pixel, minlength=num_pixels)
    sums = torch.zeros(num_pixels, 3, dtype=xyz.dtype, device=device).index_add_(0, pixel, xyz)
    mean = sums[pixel] / count[pixel].unsqueeze(1).to(xyz.dtype)
    features = torch.cat([points, depth.unsqueeze(1), xyz - mean], dim=1)
    return PointBatch(
        points=points,
        batch=batch,
        rows=rows,
        cols=cols,
        pixel=pixel,
        pixel_count=count,
        features=features,
        batch_size=batch_size,
        height=h,
        width=w,
    )
