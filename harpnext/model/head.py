"""Fusion head (per-point classifier) and the auxiliary range-image heads."""

from __future__ import annotations

import itertools
from typing import cast

import torch
from torch import nn

from harpnext.model.layers import LinearBNReLU, add_residual
from harpnext.model.mapping import PixelGather


class FusionHead(nn.Module):
    """Gathers the fused pixel map at each point and refines it with residuals from point features.

    Residuals after each layer, in order: the backbone's fused point features, then the encoder's
    256-, 128- and 64-channel outputs.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], num_classes: int):
        super().__init__()
        widths = (in_channels, *channels)
        self.mlps = nn.ModuleList(LinearBNReLU(a, b) for a, b in itertools.pairwise(widths))
        self.classifier = nn.Linear(channels[-1], num_classes)

    def forward(
        self, fused_pixels: torch.Tensor, pixel: torch.Tensor, residuals: list[torch.Tensor]
    ) -> torch.Tensor:
        first = cast(LinearBNReLU, self.mlps[0])
        x = add_residual(first.forward_parts([PixelGather(fused_pixels, pixel)]), residuals[0])
        for layer, residual in zip(self.mlps[1:], residuals[1:], strict=False):
            x = add_residual(layer(x), residual)
        return self.classifier(x)


class AuxiliaryHeads(nn.Module):
    """1x1 conv classifiers on the fused map and on stages 2, 3 and 4 (full resolution)."""

    def __init__(self, channels: int, num_classes: int, count: int = 4):
        super().__init__()
        self.heads = nn.ModuleList(nn.Conv2d(channels, num_classes, 1) for _ in range(count))

    def forward(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        return [head(m) for head, m in zip(self.heads, maps, strict=False)]
