"""Features encoder: per-point MLP on (x, y, z, i, d, xyz - pixel mean), per-pixel max, compression."""

from __future__ import annotations

import itertools

import torch
from torch import nn

from harpnext.model.layers import LinearBNReLU, bn1d, linear
from harpnext.model.mapping import points_to_pixels_at_stride
from harpnext.model.preprocess import PointBatch


class FeaturesEncoder(nn.Module):
    """Embeds points (Eq. 8) and pixels (Eq. 9).

    Returns the four point-feature tensors (64, 128, 256, 256 channels; the head reuses the first
    three) and a (B, 16, H, W) pixel map, zero at empty pixels.
    """

    def __init__(
        self,
        in_channels: int = 8,
        channels: tuple[int, ...] = (64, 128, 256, 256),
        pixel_channels: int = 16,
    ):
        super().__init__()
        self.prenorm: nn.Module = bn1d(in_channels)  # nn.Identity once folded (bn_folding)
        widths = (in_channels, *channels[:-1])
        self.mlp = nn.ModuleList(LinearBNReLU(a, b) for a, b in itertools.pairwise(widths))
        self.out = nn.Linear(channels[-2], channels[-1], bias=True)
        self.compress = nn.Linear(channels[-1], pixel_channels, bias=True)

    def forward(self, batch: PointBatch) -> tuple[list[torch.Tensor], torch.Tensor]:
        x = self.prenorm(batch.features.to(self.out.weight.dtype))  # a no-op in float32
        point_feats = []
        for layer in self.mlp:
            x = layer(x)
            point_feats.append(x)
        x = linear(x, self.out.weight, self.out.bias)
        point_feats.append(x)
        pixels = points_to_pixels_at_stride(x, batch, 1)
        occupied = (batch.pixel_count > 0).view(batch.batch_size, 1, batch.height, batch.width)
        pixels = torch.relu(self.compress(pixels.permute(0, 2, 3, 1))).permute(0, 3, 1, 2)
        return point_feats, pixels * occupied.to(pixels.dtype)
