"""The Conv-SE-NeXt block: depthwise-separable conv, squeeze-and-excitation, residual."""

from __future__ import annotations

import torch
from torch import nn

from harpnext.model.layers import bn2d, training_layout


class SqueezeExcite(nn.Module):
    """Channel attention: global average pool, 1x1 conv down, ReLU, 1x1 conv up, Hardsigmoid."""

    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        hidden = channels // reduction
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.reduce = nn.Conv2d(channels, hidden, 1, bias=True)
        self.act = nn.ReLU(inplace=True)
        self.expand = nn.Conv2d(hidden, channels, 1, bias=True)
        self.gate = nn.Hardsigmoid(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gate(self.expand(self.act(self.reduce(self.pool(x)))))


class ConvSENeXt(nn.Module):
    """One Conv-SE-NeXt block (paper Sec. III-B).

    dw k x k (stride s) -> BN -> Hardswish -> pw 1x1 -> BN -> SE -> + skip -> Hardswish.
    The skip is the identity at stride 1, else a strided 1x1 conv + BN.
    """

    def __init__(
        self,
        channels: int,
        kernel_size: int,
        padding: int,
        stride: int,
        bias: bool,
        se_reduction: int = 16,
    ):
        super().__init__()
        self.dw = nn.Conv2d(
            channels,
            channels,
            kernel_size,
            stride=stride,
            padding=padding,
            groups=channels,
            bias=bias,
        )
        # the norms are nn.Identity and skip a single conv once folded (bn_folding)
        self.dw_norm: nn.Module = bn2d(channels)
        self.dw_act = nn.Hardswish(inplace=True)
        self.pw = nn.Conv2d(channels, channels, 1, bias=bias)
        self.pw_norm: nn.Module = bn2d(channels)
        self.se = SqueezeExcite(channels, se_reduction)
        self.skip: nn.Module
        if stride != 1:
            self.skip = nn.Sequential(
                nn.Conv2d(channels, channels, 1, stride=stride, bias=False), bn2d(channels)
            )
        else:
            self.skip = nn.Identity()
        self.out_act = nn.Hardswish(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = training_layout(x, self)
        y = self.dw_act(self.dw_norm(self.dw(x)))
        y = self.se(self.pw_norm(self.pw(y)))
        return self.out_act(y + self.skip(x))
