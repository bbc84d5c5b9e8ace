"""Winograd F(4x4, 3x3) convolution of the CPU inference path against ``F.conv2d``."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from harpnext.model import winograd
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.inference_path import plain_ops
from harpnext.model.layers import ConvBNAct
from harpnext.model.network import HARPNeXt
from harpnext.model.winograd import MIN_CHANNELS, use_winograd, winograd_conv3x3, winograd_weight
from tests.helpers.dispatch import RecordedOps


def _close(got: torch.Tensor, want: torch.Tensor, rel: float = 2e-5) -> None:
    assert got.shape == want.shape
    err = (got - want).abs().max() / want.abs().max()
    assert err < rel, f"relative error {err:.2e}"


@pytest.mark.parametrize("band_bytes", [1, 4096, 1 << 30])  # a band per tile row, a few, one
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("shape", [(1, 8, 4, 4), (2, 5, 8, 12), (1, 16, 12, 20), (1, 3, 28, 8)])
def test_equals_the_direct_convolution(shape, bias, band_bytes, monkeypatch):
    monkeypatch.setattr(winograd, "CHUNK_BYTES", band_bytes)
    torch.manual_seed(0)
    c = shape[1]
    x = torch.randn(shape).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(7, c, 3, 3)
    bias_t = torch.randn(7) if bias else None
    want = F.conv2d(x, weight, bias_t, padding=1)
    got = winograd_conv3x3(x, winograd_weight(weight), bias_t)
    _close(got, want)
    assert got.is_contiguous(memory_format=torch.channels_last)
    # the borders (image and bands) are where a wrong tile offset or padding shows first
    for row in range(shape[2]):
        _close(got[..., row, :], want[..., row, :])
    _close(got[..., 0], want[..., 0])
    _close(got[..., -1], want[..., -1])


def test_only_where_it_was_measured_faster():
    conv = nn.Conv2d(MIN_CHANNELS, 4, 3, padding=1)
    x = torch.zeros(1, MIN_CHANNELS, 8, 8)
    assert not use_winograd(conv, x)  # autograd on: training keeps the convolution and its backward
    with torch.inference_mode():
        assert use_winograd(conv, x)
        assert not use_winograd(conv, x.bfloat16())  # fp32 only
        assert not use_winograd(conv, torch.zeros(1, MIN_CHANNELS, 8, 6))  # sides not multiples of 4
        assert not use_winograd(nn.Conv2d(MIN_CHANNELS - 1, 4, 3, padding=1), x[:, 1:])
        assert not use_winograd(nn.Conv2d(MIN_CHANNELS, 4, 3, padding=1, stride=2), x)
        assert not use_winograd(nn.Conv2d(MIN_CHANNELS, 4, 1), x)
        with plain_ops():
            assert not use_winograd(conv, x)


def test_the_folded_network_runs_its_widest_conv_as_winograd():
    torch.manual_seed(0)
    model = HARPNeXt("nuscenes").eval()
    for m in model.modules():  # BatchNorm statistics away from the identity, so folding matters
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2)
    folded = fold_batchnorm(model)
    wide = [m for m in folded.modules() if isinstance(m, ConvBNAct) and m.winograd is not None]
    assert [m.conv.in_channels for m in wide] == [640]  # the pixel fusion's first conv only
    assert "pixel_fuse" in next(n for n, m in folded.named_modules() if m is wide[0])
    assert not any(
        m.winograd is not None
        for m in fold_batchnorm(model, torch.bfloat16).modules()
        if isinstance(m, ConvBNAct)
    )
    assert "winograd" not in "".join(folded.state_dict())  # derived, never saved
    layer = wide[0]
    x = torch.randn(1, 640, 32, 480).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        with RecordedOps() as ops:
            got = layer(x)
        assert "aten.bmm.default" in ops.names
        assert not any("convolution" in name for name in ops.names)
        with plain_ops():
            want = layer(x)
    _close(got, want)
