"""``linear_of_parts`` (a Linear of concatenated and gathered inputs without the concatenation) and
``linear`` (oneDNN's fused CPU linear in inference, plain ops elsewhere)."""

from __future__ import annotations

import contextlib

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from harpnext.model.layers import LinearBNReLU, add_residual, linear, linear_of_parts, onednn_inference
from harpnext.model.mapping import PixelGather, pixels_to_points
from tests.helpers.dispatch import RecordedOps


def _map(b: int, c: int, h: int, w: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, c, h, w, generator=g).contiguous(memory_format=torch.channels_last)


def _mode(inference: bool) -> contextlib.AbstractContextManager:
    return torch.inference_mode() if inference else contextlib.nullcontext()


@pytest.mark.parametrize("inference", [False, True])  # plain aten ops, oneDNN's fused linear
@pytest.mark.parametrize("points", [7, 50])  # fewer points than the 24 pixels (gather first), more
@pytest.mark.parametrize("bias", [True, False])
def test_equals_the_linear_of_the_concatenation(points, bias, inference):
    with _mode(inference):
        _check_parts(points, bias)


def _check_parts(points: int, bias: bool) -> None:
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


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("rows", [0, 1, 333])
def test_fused_linear_equals_plain_linear(dtype, relu, bias, rows):
    torch.manual_seed(0)
    x = torch.randn(rows, 24).to(dtype)
    w, b = torch.randn(40, 24).to(dtype), (torch.randn(40).to(dtype) if bias else None)
    want = F.linear(x, w, b)
    want = want.relu() if relu else want
    with torch.inference_mode():
        fused = onednn_inference(x)
        with RecordedOps() as ops:
            got = linear(x, w, b, relu=relu)
    assert got.shape == (rows, 40) and got.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 2e-2
    torch.testing.assert_close(got, want, rtol=tol, atol=tol)
    assert ("mkldnn._linear_pointwise.default" in ops.names) == fused
    if dtype == torch.float32:  # fp32 oneDNN on every x86 CPU: the fast path is really the one taken
        assert fused


def test_fused_path_only_where_nothing_else_sees_the_ops():
    x = torch.randn(4, 3)
    assert not onednn_inference(x)  # autograd on: training keeps aten ops and their backward
    with torch.inference_mode():
        assert onednn_inference(x)
        assert not onednn_inference(x.half())  # oneDNN fp16 kernels only on some CPUs: plain path
        assert not onednn_inference(x.double())
        assert not onednn_inference(x.long())
    with torch.no_grad():
        assert onednn_inference(x)
    # under training the fused op is never dispatched, so gradients flow as before
    layer = LinearBNReLU(3, 2).train()
    with RecordedOps() as ops:
        layer(x).sum().backward()
    assert not any("mkldnn" in name for name in ops.names)
    assert layer.linear.weight.grad is not None


def test_folded_layer_runs_one_fused_call():
    torch.manual_seed(0)
    layer = LinearBNReLU(6, 5).eval()
    layer.norm.running_mean.uniform_(-1, 1)
    layer.norm.running_var.uniform_(0.5, 2)
    x = torch.randn(20, 6)
    with torch.inference_mode():
        want = layer(x)
        folded = LinearBNReLU(6, 5).eval()
        folded.linear = torch.nn.utils.fusion.fuse_linear_bn_eval(layer.linear, layer.norm)
        folded.norm = nn.Identity()
        with RecordedOps() as ops:
            got = folded(x)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    assert ops.names == ["mkldnn._linear_pointwise.default"]


def test_residual_is_added_in_place_only_without_autograd():
    a, r = torch.ones(3, 2), torch.full((3, 2), 2.0)
    with torch.inference_mode():
        x = a.clone()
        assert add_residual(x, r) is x and torch.equal(x, torch.full((3, 2), 3.0))
    y = torch.ones(3, 2, requires_grad=True).relu()  # ReLU's backward reads its own output
    out = add_residual(y, r)
    assert out is not y
    out.sum().backward()  # an in-place add would have broken this backward


@pytest.mark.parametrize("grad", [True, False])
def test_parts_under_autocast(grad):
    """Mixed-precision training and autocast inference: the accumulation may not be in place."""
    torch.manual_seed(0)
    pixels = _map(1, 3, 2, 4, seed=3)
    index = torch.randint(0, 8, (20,))
    a, b = torch.randn(20, 4), torch.randn(20, 2)
    layer = LinearBNReLU(3 + 4 + 2, 5).eval()
    want = layer(torch.cat([pixels_to_points(pixels, index), a, b], 1))
    with torch.set_grad_enabled(grad), torch.autocast("cpu", dtype=torch.bfloat16):
        got = layer.forward_parts([PixelGather(pixels, index), a, b])
    assert got.dtype == torch.bfloat16
    torch.testing.assert_close(got.float(), want, rtol=3e-2, atol=3e-2)


def _conv_inputs(module: nn.Module, x: torch.Tensor) -> list[torch.Tensor]:
    """The inputs every ``Conv2d`` inside ``module`` received during one forward of ``x``."""
    seen: list[torch.Tensor] = []
    hooks = [
        m.register_forward_pre_hook(lambda _m, args: seen.append(args[0]))
        for m in module.modules()
        if isinstance(m, nn.Conv2d)
    ]
    try:
        module(x)
    finally:
        for h in hooks:
            h.remove()
    return seen


@pytest.mark.parametrize("block", ["conv_bn_act", "conv_se_next"])
def test_training_convolutions_take_nchw_and_inference_keeps_channels_last(block):
    from harpnext.model.blocks import ConvSENeXt
    from harpnext.model.layers import ConvBNAct

    module = ConvBNAct(16, 16) if block == "conv_bn_act" else ConvSENeXt(16, 3, 1, 1, bias=True)
    x = _map(2, 16, 8, 12, 0)
    assert not x.is_contiguous()
    trained = _conv_inputs(module.train(), x)
    assert trained and all(t.is_contiguous() for t in trained)
    with torch.no_grad():
        inferred = _conv_inputs(module.eval(), x)
    assert inferred[0].is_contiguous(memory_format=torch.channels_last)


def test_training_layout_changes_no_result():
    from harpnext.model.layers import ConvBNAct

    module = ConvBNAct(16, 8).train()
    x = _map(2, 16, 8, 12, 1).requires_grad_(True)
    reference = module.act(module.norm(module.conv(x)))  # the channels-last path
    (g_ref,) = torch.autograd.grad(reference.square().sum(), x)
    (g_new,) = torch.autograd.grad(module(x).square().sum(), x)
    torch.testing.assert_close(module(x), reference, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(g_new, g_ref, rtol=1e-4, atol=1e-4)
