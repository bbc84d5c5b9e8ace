"""Inference-only rewrite of the network: every BatchNorm folded into the layer next to it.

In eval mode a BatchNorm is an affine map per channel, so it can be merged into the weights of the
linear or conv layer before it (and the features encoder's pre-norm into the first linear layer after
it). The folded copy computes the same function with fewer memory passes; training never uses it.
"""

from __future__ import annotations

import copy
from typing import cast

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval, fuse_linear_bn_eval

from harpnext.model.blocks import ConvSENeXt
from harpnext.model.layers import ConvBNAct, LinearBNReLU
from harpnext.model.network import HARPNeXt
from harpnext.model.winograd import winograd_fits, winograd_weight


def _bn_affine(bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """Scale and shift of an eval-mode BatchNorm: BN(x) = scale * x + shift."""
    bn = _batchnorm(bn)
    if bn.running_var is None or bn.running_mean is None:
        raise TypeError("expected a BatchNorm with running statistics")
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def _fold_prenorm(bn: nn.Module, linear: nn.Linear) -> nn.Linear:
    """Linear(BN(x)) as one Linear: W' = W diag(s), b' = b + W t."""
    scale, shift = _bn_affine(bn)
    fused = nn.Linear(linear.in_features, linear.out_features, bias=True)
    with torch.no_grad():
        fused.weight.copy_(linear.weight * scale[None, :])
        bias = linear.weight @ shift
        fused.bias.copy_(bias if linear.bias is None else bias + linear.bias)
    return fused


def _batchnorm(module: nn.Module) -> nn.modules.batchnorm._BatchNorm:
    if not isinstance(module, nn.modules.batchnorm._BatchNorm):
        raise TypeError(f"expected a BatchNorm, got {type(module).__name__}")
    return module


@torch.no_grad()
def fold_batchnorm(model: HARPNeXt, dtype: torch.dtype = torch.float32) -> HARPNeXt:
    """An eval-mode copy of ``model`` with no BatchNorm left, its weights in ``dtype``; the original
    is untouched.

    A bf16 / fp16 copy runs without autocast: autocast re-casts every weight on every call (on the
    CPU those casts and the activation casts were ~25% of a bf16 forward pass). The folding itself
    is done in float32 before the cast. The encoder casts its input features to the weights' dtype.
    """
    folded = copy.deepcopy(model).eval()
    encoder = folded.encoder
    first = cast(LinearBNReLU, encoder.mlp[0])  # the encoder's layout (harpnext.model.encoder)
    first.linear = _fold_prenorm(encoder.prenorm, first.linear)
    encoder.prenorm = nn.Identity()
    folded.eval()
    for module in folded.modules():
        if isinstance(module, LinearBNReLU):
            module.linear = fuse_linear_bn_eval(module.linear, _batchnorm(module.norm))
            module.norm = nn.Identity()
        elif isinstance(module, ConvBNAct):
            module.conv = fuse_conv_bn_eval(module.conv, _batchnorm(module.norm))
            module.norm = nn.Identity()
        elif isinstance(module, ConvSENeXt):
            module.dw = fuse_conv_bn_eval(module.dw, _batchnorm(module.dw_norm))
            module.dw_norm = nn.Identity()
            module.pw = fuse_conv_bn_eval(module.pw, _batchnorm(module.pw_norm))
            module.pw_norm = nn.Identity()
            if isinstance(module.skip, nn.Sequential):
                conv = cast(nn.Conv2d, module.skip[0])  # the strided skip: conv + BN (harpnext.model.blocks)
                module.skip = fuse_conv_bn_eval(conv, _batchnorm(module.skip[1]))
    leftover = [name for name, m in folded.named_modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if leftover:
        raise RuntimeError(f"BatchNorm layers left unfolded: {leftover}")
    # Pixel maps are channels-last (see mapping.py): store the conv weights that way too, so no
    # convolution reorders its weights on every call.
    folded = folded.to(dtype)
    for module in folded.modules():
        if isinstance(module, nn.Conv2d):
            module.weight = nn.Parameter(module.weight.contiguous(memory_format=torch.channels_last))
    if dtype == torch.float32:  # the widest 3x3 conv runs as Winograd on the CPU (winograd.py)
        for module in folded.modules():
            if not isinstance(module, ConvBNAct) or module.conv.weight.device.type != "cpu":
                continue
            if winograd_fits(module.conv):
                module.winograd = winograd_weight(module.conv.weight)
    return folded.eval()
