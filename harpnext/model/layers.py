"""Small building layers shared by the encoder, backbone and head."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from harpnext.model.mapping import PixelGather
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

    def forward_parts(self, parts: Sequence[torch.Tensor | PixelGather]) -> torch.Tensor:
        """``forward`` of the column-wise concatenation of ``parts``, without building it."""
        return self.act(self.norm(linear_of_parts(self.linear, parts)))


def linear_of_parts(linear: nn.Linear, parts: Sequence[torch.Tensor | PixelGather]) -> torch.Tensor:
    """``linear(torch.cat(parts, dim=1))`` as a sum of one product per part.

    The weight is split by input columns, so no concatenated copy of the inputs is written (on
    the CPU such a copy cost as much as a third of the matmul it feeds). A ``PixelGather`` part is
    multiplied on the map before its gather when the map has fewer rows than there are points.
    The terms are summed in a different order than one matmul's: results agree to rounding.
    """
    weight, bias = linear.weight, linear.bias
    columns: list[tuple[torch.Tensor | PixelGather, torch.Tensor]] = []
    start = 0
    for part in parts:
        width = part.pixels.shape[1] if isinstance(part, PixelGather) else part.shape[1]
        columns.append((part, weight[:, start : start + width].t()))
        start += width
    if start != linear.in_features:
        raise ValueError(f"parts have {start} columns in all, the layer takes {linear.in_features}")
    out: torch.Tensor | None = None
    for part, w in sorted(columns, key=lambda pw: not isinstance(pw[0], PixelGather)):
        if isinstance(part, PixelGather):  # gathered rows are a fresh tensor: the others add into it
            b, c, h, wd = part.pixels.shape
            rows = part.pixels.permute(0, 2, 3, 1).reshape(b * h * wd, c)
            if rows.shape[0] < part.pixel.shape[0]:
                term = _affine(rows, w, bias if out is None else None).index_select(0, part.pixel)
            else:
                term = _affine(rows.index_select(0, part.pixel), w, bias if out is None else None)
            out = term if out is None else out.add_(term)
        elif out is None:
            out = _affine(part, w, bias)
        else:
            out = out.addmm_(part, w)
    assert out is not None  # the parts cover in_features > 0 columns
    return out


def _affine(rows: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    return torch.mm(rows, w) if bias is None else torch.addmm(bias, rows, w)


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
