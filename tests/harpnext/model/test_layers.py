"""``linear_of_parts``: a Linear of concatenated (and gathered) inputs without the concatenation."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from harpnext.model.layers import LinearBNReLU, linear_of_parts
from harpnext.model.mapping import PixelGather, pixels_to_points


def _map(b: int, c: int, h: int, w: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, c, h, w, generator=g).contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize("points", [7, 50])  # fewer points than the 24 pixels (gather first), more
@pytest.mark.parametrize("bias", [True, False])
def test_equals_the_linear_of_the_concatenation(points, bias):
    torch.manual_seed(0)
    pixels = _map(2, 3, 3, 4, seed=1)
    index = torch.randint(0, 24, (points,))
    a, b = torch.randn(points, 5), torch.randn(points, 2)
    linear = nn.Linear(5 + 3 + 2, 6, bias=bias)
    parts = [a, PixelGather(pixels, index), b]  # the gather is in the middle: its columns stay there
    want = linear(torch.cat([a, pixels_to_points(pixels, index), b], dim=1))
    got = linear_of_parts(linear, parts)
    assert got.shape == (points, 6)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    only_dense = linear_of_parts(linear, [torch.cat([a, pixels_to_points(pixels, index)], 1), b])
    torch.testing.assert_close(only_dense, want, rtol=1e-5, atol=1e-5)
    two = nn.Linear(3 + 5 + 3, 4, bias=bias)  # a second gather adds into the first
    torch.testing.assert_close(
        linear_of_parts(two, [PixelGather(pixels, index), a, PixelGather(pixels.flip(2), index)]),
        two(torch.cat([pixels_to_points(pixels, index), a, pixels_to_points(pixels.flip(2), index)], 1)),
        rtol=1e-5,
        atol=1e-5,
    )
    only_gather = nn.Linear(3, 4, bias=bias)
    torch.testing.assert_close(
        linear_of_parts(only_gather, [PixelGather(pixels, index)]),
        only_gather(pixels_to_points(pixels, index)),
        rtol=1e-5,
        atol=1e-5,
    )


def test_gradients_match_in_training():
    """The trained layer (BatchNorm in batch-statistics mode) learns the same from both forms."""
    torch.manual_seed(0)
    pixels = _map(1, 4, 2, 3, seed=2).requires_grad_(True)
    points = torch.randn(9, 3, requires_grad=True)
    index = torch.randint(0, 6, (9,))
    layer = LinearBNReLU(7, 5).train()
    ref = layer(torch.cat([pixels_to_points(pixels, index), points], dim=1))
    ref.square().sum().backward()
    want = [t.grad.clone() for t in (pixels, points, layer.linear.weight)]
    for t in (pixels, points, layer.linear.weight):
        t.grad = None
    got = layer.forward_parts([PixelGather(pixels, index), points])
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
    got.square().sum().backward()
    for g, w in zip((pixels.grad, points.grad, layer.linear.weight.grad), want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-5)


def test_parts_must_cover_the_layer_input():
    linear = nn.Linear(4, 2)
    with pytest.raises(ValueError, match="parts have 3 columns in all, the layer takes 4"):
        linear_of_parts(linear, [torch.zeros(5, 3)])
    with pytest.raises(ValueError, match="parts have 0 columns in all, the layer takes 4"):
        linear_of_parts(linear, [])
