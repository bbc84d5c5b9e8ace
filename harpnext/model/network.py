"""HARP-NeXt: features encoder + multi-scale range-point fusion backbone + fusion head."""

from __future__ import annotations

import torch
from torch import nn

from harpnext.model.backbone import FusionBackbone
from harpnext.model.encoder import FeaturesEncoder
from harpnext.model.head import AuxiliaryHeads, FusionHead
from harpnext.model.layers import set_batchnorm
from harpnext.model.preprocess import PointBatch
from harpnext.presets import Preset, get_preset


class HARPNeXt(nn.Module):
    """The network of the paper, with the official implementation's exact layer dimensions."""

    def __init__(self, preset: Preset | str = "nuscenes"):
        super().__init__()
        self.preset = get_preset(preset)
        p = self.preset
        self.encoder = FeaturesEncoder(8, p.encoder_channels, p.pixel_channels)
        self.backbone = FusionBackbone(p)
        self.head = FusionHead(p.channels, p.head_channels, p.num_classes)
        self.aux_heads = AuxiliaryHeads(p.channels, p.num_classes)
        set_batchnorm(self, eps=p.bn_eps, momentum=p.bn_momentum)

    def forward(
        self, batch: PointBatch, with_aux: bool = True
    ) -> dict[str, torch.Tensor | list[torch.Tensor]]:
        """``logits`` (N, C) per point; ``aux`` four (B, C, H, W) maps when ``with_aux``."""
        point_feats, pixels = self.encoder(batch)
        fused_pixels, fused_points, maps = self.backbone(batch, pixels, point_feats[-1])
        residuals = [fused_points, point_feats[2], point_feats[1], point_feats[0]]
        out: dict = {"logits": self.head(fused_pixels, batch.pixel, residuals)}
        if with_aux:
            out["aux"] = self.aux_heads([fused_pixels, maps[2], maps[3], maps[4]])
        return out


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters (BatchNorm running statistics excluded)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
