"""Small building layers shared by the encoder, backbone and head."""

from __future__ import annotations

import functools
import platform
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from harpnext.model.inference_path import cpu_inference
from harpnext.model.mapping import PixelGather
from harpnext.model.winograd import use_winograd, winograd_conv3x3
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


def training_layout(x: torch.Tensor, module: nn.Module) -> torch.Tensor:
    """``x`` in the memory layout ``module``'s convolutions should take it in.

    Pixel maps are channels-last (``mapping.py``): the CPU inference convolutions run fastest that
    way. A convolution that is trained on the CPU runs them as NCHW instead: oneDNN's channels-last
    backward costs 5-7 times its forward there, NCHW's about 2.2 times (the head's 640 -> 256 3x3
    convolution of two VLP-16 scans: 5.4 s against 2.0 s, forward 0.75 against 0.90 s): a training
    step takes 1.62 times less CPU (``benchmarks/ab_network.py --train``), a whole fine-tune 1.42
    times less. Elsewhere (inference, CUDA) ``x`` is returned as it is.
    """
    if module.training and x.device.type == "cpu" and torch.is_grad_enabled():
        return x.contiguous()
    return x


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
        if isinstance(self.norm, nn.Identity) and onednn_inference(x):  # folded: one fused call
            return linear(x, self.linear.weight, self.linear.bias, relu=True)
        return self.act(self.norm(self.linear(x)))

    def forward_parts(self, parts: Sequence[torch.Tensor | PixelGather]) -> torch.Tensor:
        """``forward`` of the column-wise concatenation of ``parts``, without building it."""
        return self.finish(linear_of_parts(self.linear, parts))

    def finish(self, products: torch.Tensor) -> torch.Tensor:
        """BatchNorm and ReLU of ``products``, the output of ``self.linear`` (e.g. a ``LinearSum``'s)."""
        return relu_(self.norm(products))


@functools.cache
def _onednn_dtypes() -> frozenset[torch.dtype]:
    """Dtypes oneDNN's fused linear is used for: x86 CPUs only (where PyTorch's oneDNN build is the
    one measured), bf16 where the CPU has bf16 instructions."""
    if platform.machine().lower() not in ("x86_64", "amd64") or not torch.backends.mkldnn.is_available():
        return frozenset()
    bf16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return frozenset({torch.float32, torch.bfloat16} if bf16 else {torch.float32})


def onednn_inference(x: torch.Tensor) -> bool:
    """Whether ``linear`` may run ``x`` through oneDNN's fused CPU kernel.

    Only for inference (no autograd) on an x86 CPU, in float32 or in bf16 where the CPU has bf16
    instructions, outside autocast (which casts aten's linear, not oneDNN's op), and neither under
    ONNX export nor under ``torch.compile``, which see plain ops.
    """
    return cpu_inference(x) and x.dtype in _onednn_dtypes() and not torch.is_autocast_enabled("cpu")


def linear(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, *, relu: bool = False
) -> torch.Tensor:
    """``x @ weight.T + bias``, then ReLU when ``relu``: ``F.linear`` with the ReLU fused in.

    On the CPU in inference this is one oneDNN matmul whose bias and ReLU run in its epilogue:
    ``addmm`` first writes the broadcast bias into a fresh output (a full memory pass, page faults
    included) and the ReLU is another, which together cost as much as the matmul on tall point
    matrices (30k points x 128-256 channels). Elsewhere it is ``F.linear`` and an in-place ReLU.
    """
    if onednn_inference(x):
        return torch.ops.mkldnn._linear_pointwise(
            x, weight.contiguous(), bias, "relu" if relu else "none", [], ""
        )
    y = F.linear(x, weight, bias)
    return torch.relu_(y) if relu else y


def relu_(x: torch.Tensor) -> torch.Tensor:
    """In-place ReLU; for bf16 / fp16 on the CPU without autograd, a clamp of the bit patterns.

    A 16-bit float is sign-magnitude: read as int16, every value with the sign bit set (the
    negatives and -0.0) is a negative integer, and clamping those to 0 writes +0.0, which is
    ReLU for every non-NaN value (a NaN with its sign bit set becomes 0). torch's bf16 ``clamp_min_``
    converts each element to float and back on the CPU and ran 4x slower than the int16 clamp on
    (122,880 x 128) point features.
    """
    if x.dtype in (torch.bfloat16, torch.float16) and cpu_inference(x):
        x.view(torch.int16).clamp_min_(0)
        return x
    return torch.relu_(x)


def add_residual(x: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """``x + residual``, written into ``x`` when no autograd records it (no fresh output to fault in)."""
    return x + residual if torch.is_grad_enabled() else x.add_(residual)


def linear_of_parts(layer: nn.Linear, parts: Sequence[torch.Tensor | PixelGather]) -> torch.Tensor:
    """``layer(torch.cat(parts, dim=1))`` as a sum of one product per part.

    The weight is split by input columns, so no concatenated copy of the inputs is written (on
    the CPU such a copy cost as much as a third of the matmul it feeds). A ``PixelGather`` part is
    multiplied on the map before its gather when the map has fewer rows than there are points.
    The terms are summed in a different order than one matmul's: results agree to rounding.
    """
    weight, bias = layer.weight, layer.bias
    columns: list[tuple[torch.Tensor | PixelGather, torch.Tensor]] = []
    start = 0
    for part in parts:
        width = part.pixels.shape[1] if isinstance(part, PixelGather) else part.shape[1]
        columns.append((part, weight[:, start : start + width]))
        start += width
    if start != layer.in_features:
        raise ValueError(f"parts have {start} columns in all, the layer takes {layer.in_features}")
    out: torch.Tensor | None = None
    for part, w in sorted(columns, key=lambda pw: not isinstance(pw[0], PixelGather)):
        if isinstance(part, PixelGather):  # gathered rows are a fresh tensor: the others add into it
            b, c, h, wd = part.pixels.shape
            rows = part.pixels.permute(0, 2, 3, 1).reshape(b * h * wd, c)
            first_bias = bias if out is None else None
            if rows.shape[0] < part.pixel.shape[0]:
                term = linear(rows, w, first_bias).index_select(0, part.pixel)
            else:
                term = linear(rows.index_select(0, part.pixel), w, first_bias)
            out = term if out is None else out.add_(term)
        else:
            out = add_product(out, part, w, bias)
    assert out is not None  # the parts cover in_features > 0 columns
    return out


def add_product(
    out: torch.Tensor | None, x: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """``out + x @ w.T``, added into ``out`` where autocast allows; ``x @ w.T + bias`` when ``out``
    is None (the first term carries the bias)."""
    if out is None:
        return linear(x, w, bias)
    if torch.is_autocast_enabled(x.device.type):  # in-place ops are not autocast
        return torch.addmm(out, x, w.t())
    return out.addmm_(x, w.t())


class LinearSum:
    """``layer(torch.cat(parts, dim=1))`` of dense parts handed over one at a time, in column order.

    Each part is multiplied as it comes (the sum of ``linear_of_parts``, in the same order), so a
    caller that makes the parts one after another need not keep them all until the last exists.
    """

    def __init__(self, layer: nn.Linear):
        self.layer = layer
        self.columns = 0  # columns of the weight used so far
        self.out: torch.Tensor | None = None

    def add(self, part: torch.Tensor) -> None:
        """Add ``part``'s product with the next ``part.shape[1]`` columns of the weight."""
        start, self.columns = self.columns, self.columns + part.shape[1]
        if self.columns > self.layer.in_features:
            raise ValueError(f"parts have over {self.layer.in_features} columns, the layer's inputs")
        self.out = add_product(self.out, part, self.layer.weight[:, start : self.columns], self.layer.bias)

    def total(self) -> torch.Tensor:
        """The layer's output: every column of the weight must have had its part."""
        if self.out is None or self.columns != self.layer.in_features:
            raise ValueError(
                f"parts have {self.columns} columns in all, the layer takes {self.layer.in_features}"
            )
        return self.out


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
        # the folded weight in Winograd form (``winograd_weight``), set by ``fold_batchnorm`` where
        # ``use_winograd`` can hold; a buffer, so it follows ``.to(device)``, but not saved
        self.winograd: torch.Tensor | None
        self.register_buffer("winograd", None, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.winograd is not None and use_winograd(self.conv, x):
            return self.act(winograd_conv3x3(x, self.winograd, self.conv.bias))
        return self.act(self.norm(self.conv(training_layout(x, self))))

    def forward_parts(self, parts: Sequence[torch.Tensor]) -> torch.Tensor:
        """``forward`` of the channel concatenation of ``parts`` (maps of one size); the Winograd
        path concatenates them a band of rows at a time, so the whole concatenated map never exists."""
        if self.winograd is not None and use_winograd(self.conv, parts[0]):
            return self.act(winograd_conv3x3(parts, self.winograd, self.conv.bias))
        return self.forward(torch.cat(list(parts), dim=1))
