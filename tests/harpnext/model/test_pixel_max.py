"""The layered per-pixel max (CPU inference) against ``index_reduce``, and the pooled coarse maps."""

from __future__ import annotations

import pytest
import torch

from harpnext.model.mapping import points_to_pixels, points_to_pixels_at_stride
from harpnext.model.pixel_max import layered_max, max_layers, use_layers
from harpnext.model.preprocess import ladder_size, preprocess
from harpnext.presets import get_preset


def _reference(features: torch.Tensor, pixel: torch.Tensor, num_pixels: int) -> torch.Tensor:
    """Zero map, max of each pixel's points: the definition, one pixel at a time."""
    out = torch.zeros(num_pixels, features.shape[1], dtype=features.dtype)
    for p in pixel.unique().tolist():
        out[p] = features[pixel == p].max(0).values
    return out


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_layered_max_is_the_per_pixel_max(dtype):
    g = torch.Generator().manual_seed(0)
    pixel = torch.randint(0, 40, (300,), generator=g)  # ~7.5 points per pixel, some pixels empty
    pixel[:5] = 7  # one crowded pixel: more layers
    features = torch.randn(300, 6, generator=g).to(dtype)
    layers = max_layers(pixel, 300)
    assert len(layers.rows) == int(torch.bincount(pixel).max())
    for rows, pixels in zip(layers.rows, layers.pixels, strict=True):
        assert pixels.unique().numel() == pixels.numel()  # a pixel at most once per layer
        assert torch.equal(pixel[rows], pixels)
    assert sorted(torch.cat(layers.rows).tolist()) == list(range(300))  # every point once
    got = layered_max(features, layers, 48)
    assert torch.equal(got, _reference(features, pixel, 48))
    index_reduce = points_to_pixels(features, pixel, 1, 6, 8)  # the path elsewhere
    assert torch.equal(got.view(1, 6, 8, 6).permute(0, 3, 1, 2), index_reduce)


def test_padding_rows_and_empty_batches():
    pixel = torch.tensor([3, 1, 3, 2])
    features = torch.tensor([[1.0], [-2.0], [5.0], [-1.0]])
    padded_pixel = torch.cat([pixel, pixel[-1:].repeat(4)])  # ladder padding: copies of the last point
    padded = torch.cat([features, features[-1:].repeat(4, 1)])
    layers = max_layers(padded_pixel, 4)  # the copies are left out of the layers
    assert sum(r.numel() for r in layers.rows) == 4
    assert layered_max(padded, layers, 5).flatten().tolist() == [0.0, -2.0, -1.0, 5.0, 0.0]
    empty = max_layers(torch.zeros(0, dtype=torch.long), 0)
    assert empty.rows == () and torch.equal(layered_max(torch.zeros(0, 2), empty, 3), torch.zeros(3, 2))


def test_only_in_cpu_inference():
    x = torch.zeros(2, 2)
    assert not use_layers(x)  # autograd: index_reduce, with its backward
    with torch.inference_mode():
        assert use_layers(x)


@pytest.mark.parametrize("stride", [1, 2, 4, 8])
def test_coarse_maps_are_pooled_full_maps(stride):
    """Same map as ``points_to_pixels`` at the stride's pixel index, padding included."""
    preset = get_preset("nuscenes")
    g = torch.Generator().manual_seed(1)
    n = 3000
    xyz = torch.randn(n, 3, generator=g) * torch.tensor([20.0, 20.0, 2.0])
    points = torch.cat([xyz, torch.rand(n, 1, generator=g)], 1)
    batch = preprocess(points, [1800, 1200], preset, padded_size=ladder_size(n))
    assert batch.points.shape[0] > n  # padded
    features = torch.rand(batch.points.shape[0], 5, generator=g)
    features[n:] = features[n - 1]  # padding rows copy the last real row at every layer
    h, w = preset.height // stride, preset.width // stride
    want = points_to_pixels(features, batch.pixel_at_stride(stride), 2, h, w, nonnegative=True)
    with torch.inference_mode():
        got = points_to_pixels_at_stride(features, batch, stride, nonnegative=True)
        signed = features - 0.5  # negative values: only the full-resolution map takes layers
        got_signed = points_to_pixels_at_stride(signed, batch, stride)
    assert batch._max_layers is not None  # built once, kept for the batch's other maps
    assert torch.equal(got, want)
    assert got.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(got_signed, points_to_pixels(signed, batch.pixel_at_stride(stride), 2, h, w))
