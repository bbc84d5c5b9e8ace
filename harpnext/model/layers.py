"""Small building layers shared by the encoder, backbone and head."""

from __future__ import annotations

import torch
from torch import nn

from harpnext.presets import Preset

# A layer built on its own gets the presets' default BatchNorm settings; ``HARPNeXt`` then sets every
# BatchNorm of the network to its own preset's ``bn_eps`` / ``bn_momentum`` (``set_batchnorm``).
BN_EPS: float = Preset.bn_eps
BN_MOMENTUM: float = Preset.bn_momentum


def bn1d(channels: int) -> nn.BatchNorm1d:
    """BatchNorm1d with the presets' default eps and momentum."""
    return nn.BatchNorm1d(channels, eps=BN_EPS, momentum=BN_MOMENTUM)


def bn2d(channels: int) -> nn.BatchNorm2d:
    """BatchNorm2d with the presets' default eps and momentum."""
    return nn.BatchNorm2d(channels, eps=BN_EPS, momentum=BN_MOMENTUM)


def set_batchnorm(model: nn.Module, *, eps: float, momentum: float) -> None:
    """Set eps and momentum of every BatchNorm in ``model``."""
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eps = eps
            module.momentum = momentum


class LinearBNReLU(nn.Module):
    """Per-point ``Linear`` (no bias) + BatchNorm1d + ReLU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels, bias=False)
        self.norm: nn.Module = bn1d(out_channels)  # nn.Identity once folded (bn_folding)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.linear(x)))


class ConvBNAct(nn.Module):
    """``Conv2d`` (no bias) + BatchNorm2d + an activation (Hardswish unless told otherwise)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        act: nn.Module | None = None,
    ):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False)
        self.norm: nn.Module = bn2d(out_channels)  # nn.Identity once folded (bn_folding)
        self.act = act if act is not None else nn.Hardswish(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))
