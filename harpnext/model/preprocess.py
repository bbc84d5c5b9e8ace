"""Device-side pre-processing (the paper's Fig. 2): raw points in, network inputs out.

Raw (x, y, z, intensity) of a whole batch travel to the device once, concatenated, with per-scan
sizes (offset batching). Depth, projection, pixel index and per-pixel cluster means are computed
there with torch only: no numpy and no host round trip.

Shape ladder: the per-point layers see one (N, C) matrix per batch, and the CPU's bf16/fp16 kernels
(oneDNN brgemm) build and keep per-shape state for every new N (about 8 MB on the tiny preset, more
on nuScenes). A log whose scans all differ in point count would grow without bound, so
``preprocess(..., padded_size=ladder_size(n))`` rounds the point count up to a few fixed sizes
(``ladder_size``: 8 steps per octave, at most 12.5 % padding). The padding rows are copies of the
batch's last real point: same scan, pixel and features at every layer, so a per-pixel max is
unchanged, the pixel was occupied already, and the cluster means and ``pixel_count`` are computed
from real points only. Every per-point layer is row-wise and BatchNorm runs in eval mode, so no real
point's result depends on the padding; callers read the first ``num_points`` rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from harpnext.model.pixel_max import MaxLayers, max_layers, use_layers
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
    num_points: int = -1  # real points: rows from here on are padding (copies); -1: no padding
    _max_layers: MaxLayers | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def num_real(self) -> int:
        """Rows that are real points (the rest, if any, are ``padded_size`` copies)."""
        return self.points.shape[0] if self.num_points < 0 else self.num_points

    def max_layers(self, features: torch.Tensor) -> MaxLayers | None:
        """The rank layers of the full-resolution pixels (``harpnext.model.pixel_max``), built on
        first use and kept for the batch's other maxima; None where ``index_reduce`` runs instead."""
        if not use_layers(features):
            return None
        if self._max_layers is None:
            self._max_layers = max_layers(self.pixel, self.num_real)
        return self._max_layers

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


#: smallest ladder step: below 2,048 points every multiple of 256 is a rung
LADDER_MIN_STEP = 256
#: rungs per octave (a power of two): padding is at most 1 / LADDER_STEPS_PER_OCTAVE of the count
LADDER_STEPS_PER_OCTAVE = 8


def ladder_size(n: int) -> int:
    """``n`` rounded up to the shape ladder: a multiple of 2**(floor(log2 n) - 3), at least 256.

    Between 16,384 and 32,768 points the step is 2,048 (26,000 runs as 26,624, 27,000 as 28,672);
    a sensor whose point count varies by +-10 % touches two or three sizes, and every count up to
    2**24 maps to one of 112.
    """
    if n <= 0:
        return 0
    step = max(LADDER_MIN_STEP, (1 << max(n.bit_length() - 1, 0)) // LADDER_STEPS_PER_OCTAVE)
    return -(-n // step) * step


def _raw_points(points: torch.Tensor) -> torch.Tensor:
    """The (N, 4) float32 x, y, z, intensity columns of ``points``; ``ValueError`` for another shape."""
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points must be (N, 4) x, y, z, intensity; got {tuple(points.shape)}")
    return points[:, :4].float()


def pixel_means(xyz: torch.Tensor, pixel: torch.Tensor, num_pixels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Points per pixel (``num_pixels``,) and, for every point, the mean xyz of its pixel (N, 3)."""
    count = torch.bincount(pixel, minlength=num_pixels)
    sums = torch.zeros(num_pixels, 3, dtype=xyz.dtype, device=xyz.device).index_add_(0, pixel, xyz)
    mean = sums[pixel] / count[pixel].unsqueeze(1).to(xyz.dtype)
    return count, mean


def pad_rows(tensors: tuple[torch.Tensor, ...], padded_size: int) -> tuple[torch.Tensor, ...]:
    """Each tensor's rows followed by copies of its last row, to ``padded_size`` rows (one gather)."""
    n = tensors[0].shape[0]
    device = tensors[0].device
    fill = torch.full((padded_size - n,), n - 1, dtype=torch.long, device=device)
    take = torch.cat([torch.arange(n, device=device), fill])
    return tuple(t.index_select(0, take) for t in tensors)


def preprocess(
    points: torch.Tensor,
    sizes: torch.Tensor | list[int],
    preset: Preset,
    *,
    padded_size: int | None = None,
) -> PointBatch:
    """Project a concatenated batch of raw points and build the 8 per-point encoder inputs.

    ``points`` must be finite with non-zero depth; the Segmenter filters others out beforehand.
    With ``padded_size`` larger than the point count, the batch is padded to that many rows with
    copies of the last point (see the module docstring); ``num_points`` keeps the real count.
    """
    points = _raw_points(points)
    sizes_t = torch.as_tensor(sizes, dtype=torch.long)
    batch_size = int(sizes_t.numel())
    batch = batch_index(sizes_t, points.device)
    xyz = points[:, :3]
    depth = point_depth(xyz)
    rows, cols = spherical_projection(xyz, preset.height, preset.width, preset.fov_up, preset.fov_down, depth)
    h, w = preset.height, preset.width
    pixel = (batch * h + rows) * w + cols
    count, mean = pixel_means(xyz, pixel, batch_size * h * w)
    features = torch.cat([points, depth.unsqueeze(1), xyz - mean], dim=1)
    n = points.shape[0]
    num_points = -1
    if padded_size is not None and padded_size > n > 0:
        num_points = n
        points, batch, rows, cols, pixel, features = pad_rows(
            (points, batch, rows, cols, pixel, features), padded_size
        )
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
        num_points=num_points,
    )
