"""Small building layers shared by the encoder, backbone and head."""

from __future__ import annotations

from torch import nn

BN_EPS = 1e-3
BN_MOMENTUM = 0.01


def bn1d(channels: int) -> nn.BatchNorm1d:
    return nn.BatchNorm1d(channels, eps=BN_EPS, momentum=BN_MOMENTUM)


def bn2d(channels: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(channels, eps=BN_EPS, momentum=BN_MOMENTUM)


class LinearBNReLU(nn.Module):
    """Per-point ``Linear`` (no bias) + BatchNorm1d + ReLU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels, bias=False)
        self.norm = bn1d(out_channels)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x):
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
        self.norm = bn2d(out_channels)
        self.act = act if act is not None else nn.Hardswish(inplace=True)

    def forward(self, x):
        return self.act(self.norm(self.conv(x)))
