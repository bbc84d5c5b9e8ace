"""Per-pixel max of point features on the CPU in inference, as row copies and element-wise maxima.

``index_reduce(amax)`` walks the points one by one on the CPU: on a SemanticKITTI scan (117k
points) each of the network's five per-pixel maxima took 20-90 ms in bf16. Dealt into rank
layers (layer r holds the r-th point of every pixel that has more than r), no pixel repeats within
a layer, so the max is a copy of layer 0 into a zero map followed, per further layer, by a gather,
an element-wise maximum and a copy back: vectorised row operations, and few of them, because a
range-image pixel holds a handful of points (4 at most on both reference scans). The layers are
built once per batch and serve every full-resolution max; a coarser map of non-negative features
is the max-pool of the full-resolution one (see ``mapping.points_to_pixels_at_stride``).
The result is bit-identical to ``index_reduce`` (a max is exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from harpnext.model.inference_path import cpu_inference


@dataclass(frozen=True)
class MaxLayers:
    """The real points of a batch dealt by their rank within their pixel."""

    rows: tuple[torch.Tensor, ...]  # per layer: point rows (int64), each pixel at most once
    pixels: tuple[torch.Tensor, ...]  # per layer: those points' linear pixel index


def max_layers(pixel: torch.Tensor, num_real: int) -> MaxLayers:
    """Rank layers of the first ``num_real`` points (padding rows copy the last real point, so
    leaving them out changes no max). One host sync: the layer sizes."""
    real = pixel[:num_real]
    order = torch.argsort(real, stable=True)
    sorted_pixel = real[order]
    first = torch.searchsorted(sorted_pixel, sorted_pixel)  # where each pixel's run starts
    rank = torch.arange(real.numel(), device=pixel.device) - first
    by_rank = torch.argsort(rank, stable=True)
    sizes = torch.bincount(rank).tolist() if real.numel() else []
    return MaxLayers(
        rows=tuple(order[by_rank].split(sizes)), pixels=tuple(sorted_pixel[by_rank].split(sizes))
    )


def layered_max(features: torch.Tensor, layers: MaxLayers, num_pixels: int) -> torch.Tensor:
    """(num_pixels, C) per-pixel max of ``features`` rows, zero where no point falls."""
    flat = features.new_zeros(num_pixels, features.shape[1])
    if not layers.rows:
        return flat
    flat.index_copy_(0, layers.pixels[0], features.index_select(0, layers.rows[0]))
    for rows, pixels in zip(layers.rows[1:], layers.pixels[1:], strict=True):
        current = flat.index_select(0, pixels)
        torch.maximum(current, features.index_select(0, rows), out=current)
        flat.index_copy_(0, pixels, current)
    return flat


def use_layers(features: torch.Tensor) -> bool:
    """The layered max runs in CPU inference only (CUDA's atomics make ``index_reduce`` fast there;
    training keeps its backward)."""
    return cpu_inference(features)
