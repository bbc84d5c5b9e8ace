"""The backbone's final fusion without its concatenations: ``LinearSum`` (point side), the Winograd
convolution of channel parts (pixel side), and the peak of live tensors they keep down."""

from __future__ import annotations

import contextlib
import weakref

import pytest
import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

from harpnext.bench.scangen import generate_scan
from harpnext.model import winograd
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.inference_path import plain_ops
from harpnext.model.layers import ConvBNAct, LinearSum, linear_of_parts
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import preprocess
from harpnext.model.winograd import winograd_conv3x3, winograd_weight
from harpnext.presets import get_preset


class LiveBytes(TorchDispatchMode):
    """The most bytes of tensor storage made under it and alive at once."""

    def __init__(self) -> None:
        super().__init__()
        self.refs: dict[int, int] = {}
        self.sizes: dict[int, int] = {}
        self.live = self.peak = 0

    def _drop(self, key: int) -> None:
        self.refs[key] -= 1
        if self.refs[key] == 0:
            del self.refs[key]
            self.live -= self.sizes.pop(key)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        out = func(*args, **(kwargs or {}))
        for t in out if isinstance(out, (tuple, list)) else [out]:
            if not isinstance(t, torch.Tensor) or t.untyped_storage().data_ptr() == 0:
                continue
            key = t.untyped_storage().data_ptr()
            if key not in self.refs:
                self.refs[key], self.sizes[key] = 0, t.untyped_storage().nbytes()
                self.live += self.sizes[key]
            self.refs[key] += 1
            weakref.finalize(t, self._drop, key)
        self.peak = max(self.peak, self.live)
        return out


@pytest.mark.parametrize("inference", [False, True])
def test_linear_sum_is_linear_of_parts(inference: bool) -> None:
    torch.manual_seed(0)
    parts = [torch.randn(40, 3), torch.randn(40, 5), torch.randn(40, 2)]
    layer = nn.Linear(10, 6)
    with torch.inference_mode() if inference else contextlib.nullcontext():
        total = LinearSum(layer)
        for part in parts:
            total.add(part)
        assert torch.equal(total.total(), linear_of_parts(layer, parts))  # the same sum, in the same order
    short = LinearSum(layer)
    short.add(parts[0])
    with pytest.raises(ValueError, match="3 columns in all"):
        short.total()
    with pytest.raises(ValueError, match="over 10 columns"):
        short.add(torch.randn(40, 8))


@pytest.mark.parametrize("band_bytes", [1, 1 << 30])  # a band per tile row, one band
def test_winograd_of_parts_is_winograd_of_the_concatenation(
    band_bytes: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(winograd, "CHUNK_BYTES", band_bytes)
    torch.manual_seed(0)
    parts = [torch.randn(2, c, 12, 8).contiguous(memory_format=torch.channels_last) for c in (3, 5, 2)]
    u, bias = winograd_weight(torch.randn(7, 10, 3, 3)), torch.randn(7)
    assert torch.equal(winograd_conv3x3(parts, u, bias), winograd_conv3x3(torch.cat(parts, 1), u, bias))


def test_conv_forward_parts_is_forward_of_the_concatenation() -> None:
    torch.manual_seed(0)
    layer = ConvBNAct(640, 8).eval()
    layer.winograd = winograd_weight(layer.conv.weight)
    parts = [torch.randn(1, 128, 8, 12).contiguous(memory_format=torch.channels_last) for _ in range(5)]
    with torch.inference_mode():
        assert torch.equal(layer.forward_parts(parts), layer(torch.cat(parts, 1)))  # Winograd
        with plain_ops():
            assert torch.equal(layer.forward_parts(parts), layer(torch.cat(parts, 1)))  # the conv


def test_the_folded_forward_keeps_few_full_size_tensors() -> None:
    """A 12,288-point nuScenes scan: the CPU inference forward had 202 MiB of tensors alive at once
    with every scale's points, the 640-channel concatenation and two Winograd bands' buffers kept
    together; 121 MiB without them."""
    torch.manual_seed(0)
    preset = get_preset("nuscenes")
    model = fold_batchnorm(HARPNeXt(preset).eval())
    points = torch.from_numpy(generate_scan(preset, 12_288, seed=0))
    batch = preprocess(points, torch.tensor([points.shape[0]]), preset)
    with torch.inference_mode():
        model(batch, with_aux=False)  # weights reordered on first use are not the forward's
        with LiveBytes() as live:
            model(batch, with_aux=False)
    assert live.peak < 140 * 2**20, f"{live.peak / 2**20:.1f} MiB alive at once"
