"""Multi-scale range-point fusion backbone (paper Sec. III-B, Fig. 4).

Stems embed pixels and points, four stages of one Conv-SE-NeXt block each refine the pixel map
and the point features together, and the final fusion concatenates every scale.
"""

from __future__ import annotations

import itertools
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from harpnext.model.blocks import ConvSENeXt
from harpnext.model.layers import ConvBNAct, LinearBNReLU, LinearSum
from harpnext.model.mapping import PixelGather, points_to_pixels_at_stride
from harpnext.model.preprocess import PointBatch
from harpnext.presets import Preset


class FusionStage(nn.Module):
    """One backbone stage: block, point update, and residual-attentive multi-scale pixel fusion."""

    def __init__(self, preset: Preset, stride: int):
        super().__init__()
        c = preset.channels
        self.block = ConvSENeXt(
            c, preset.dw_kernel, preset.dw_padding, stride, preset.block_bias, preset.se_reduction
        )
        self.point_update = LinearBNReLU(2 * c, c)
        self.fusion = ConvBNAct(2 * c, c)
        self.attention = nn.Sequential(ConvBNAct(c, c), ConvBNAct(c, c, act=nn.Sigmoid()))
        self.align_corners = preset.fusion_align_corners

    def forward(
        self, x: torch.Tensor, points: torch.Tensor, previous: torch.Tensor, pixel: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x: pixel map, points: point features, previous: point-derived map of the previous scale,
        pixel: each point's linear index at this stage's resolution."""
        x = self.block(x)
        points = self.point_update.forward_parts([PixelGather(x, pixel), points])
        previous = F.interpolate(
            previous, size=x.shape[2:], mode="bilinear", align_corners=self.align_corners
        )
        fused = self.fusion(torch.cat([previous, x], dim=1))
        x = x + self.attention(fused) * fused
        return x, points


class FusionBackbone(nn.Module):
    """Stems, four fusion stages and the final pixel/point fusion."""

    def __init__(self, preset: Preset):
        super().__init__()
        c = preset.channels
        stem = (preset.pixel_channels, *preset.stem_channels)
        self.pixel_stem = nn.Sequential(*(ConvBNAct(a, b) for a, b in itertools.pairwise(stem)))
        self.point_stem = LinearBNReLU(stem[-1] + preset.encoder_channels[-1], c)
        self.fusion_stem = ConvBNAct(2 * c, c)
        self.strides = tuple(preset.strides)
        self.stages = nn.ModuleList(FusionStage(preset, s) for s in self.strides)
        n = len(self.strides) + 1
        self.pixel_fuse = nn.Sequential(ConvBNAct(n * c, 2 * c), ConvBNAct(2 * c, c))
        self.point_fuse = nn.Sequential(LinearBNReLU(n * c, 2 * c), LinearBNReLU(2 * c, c))

    def forward(
        self, batch: PointBatch, pixels: torch.Tensor, point_feats: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """Returns the fused full-resolution pixel map, the fused point features, and the stage maps
        upsampled to full resolution (for the auxiliary heads).

        The point fusion's first layer takes each scale's point features as that scale makes them
        (``LinearSum``), so no scale's points are kept to the end; the pixel fusion convolves the
        scales' maps without a concatenated copy where it can (``ConvBNAct.forward_parts``).
        """
        size = (batch.height, batch.width)
        x = self.pixel_stem(pixels)
        points = self.point_stem.forward_parts([PixelGather(x, batch.pixel), point_feats])
        previous = points_to_pixels_at_stride(points, batch, 1, nonnegative=True)
        x = self.fusion_stem(torch.cat([previous, x], dim=1))
        first = cast(LinearBNReLU, self.point_fuse[0])
        point_sum = LinearSum(first.linear)
        point_sum.add(points)
        maps, scale = [x], 1
        for i, stage in enumerate(self.stages):
            scale *= self.strides[i]
            x, points = stage(x, points, previous, batch.pixel_at_stride(scale))
            if i + 1 < len(self.stages):
                previous = points_to_pixels_at_stride(points, batch, scale, nonnegative=True)
            maps.append(x)
            point_sum.add(points)
        del x, points, previous
        fused_points = self.point_fuse[1](first.finish(point_sum.total()))
        del point_sum
        full = [maps[0]] + [m if m.shape[2:] == size else _upsample(m, size) for m in maps[1:]]
        del maps
        fused_pixels = cast(ConvBNAct, self.pixel_fuse[0]).forward_parts(full)
        return self.pixel_fuse[1](fused_pixels), fused_points, full


def _upsample(m: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``m`` bilinearly upsampled to ``size`` (corners aligned), for the final fusion."""
    return F.interpolate(m, size=size, mode="bilinear", align_corners=True)
