"""Winograd F(4x4, 3x3) convolution for the widest 3x3 convolution on the CPU inference path.

The 640->256 3x3 fusion convolution at full resolution is 40 % of the network's multiply-adds
(22.6 of 56.2 GMACs on a nuScenes scan), and oneDNN already runs it at the CPU's matmul rate, so
only fewer multiplications make it faster. Winograd's minimal filtering (Lavin & Gray, 2016)
computes each 4x4 output tile from a 6x6 input tile with 36 products per channel pair instead of
144: the input tiles are transformed (``B^T d B``, here one GEMM with the 36x36 Kronecker
product), multiplied with the transformed weights (``G g G^T``, computed once) as 36 batched
matmuls, and transformed back (``A^T m A``). PyTorch's oneDNN path offers no Winograd algorithm.

Measured on the 2-core dev machine (fp32, 2 threads), the whole image at once: 144 -> 78 ms for
nuScenes' 640->256 conv, 310 -> 170 ms for SemanticKITTI's; in bands of tile rows (as now, for
memory) 145 -> 87 and 319-404 -> 197-206 ms. The narrower 256->128 convs ran 1.2-1.4x faster
this way in a micro-benchmark but gave 1.01x on the whole network (the 36 batched products are
small GEMMs, and the transforms are memory-bound passes that cost what the products save), and
128->128 gained nothing, so only convs with at least ``MIN_CHANNELS`` inputs take this path.
Relative error against a float64 convolution: 7e-6 (direct fp32: 1.7e-6). fp32 only: the
transforms' coefficients (up to 8 and 1/24) cost bf16 too much precision.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from harpnext.model.inference_path import cpu_inference

#: input channels from which a 3x3 conv runs as Winograd (the 640-channel fusion conv of both presets)
MIN_CHANNELS = 512
#: transformed input tiles held at once: the image is done in bands of tile rows this size
CHUNK_BYTES = 16 << 20
#: float64 bytes of the transformed weight made at once by ``winograd_weight``
WEIGHT_CHUNK_BYTES = 4 << 20

_BT = torch.tensor(
    [
        [4, 0, -5, 0, 1, 0],
        [0, -4, -4, 1, 1, 0],
        [0, 4, -4, -1, 1, 0],
        [0, -2, -1, 2, 1, 0],
        [0, 2, -1, -2, 1, 0],
        [0, 4, 0, -5, 0, 1],
    ],
    dtype=torch.float64,
)
_G = torch.tensor(
    [
        [1 / 4, 0, 0],
        [-1 / 6, -1 / 6, -1 / 6],
        [-1 / 6, 1 / 6, -1 / 6],
        [1 / 24, 1 / 12, 1 / 6],
        [1 / 24, -1 / 12, 1 / 6],
        [0, 0, 1],
    ],
    dtype=torch.float64,
)
_AT = torch.tensor(
    [[1, 1, 1, 1, 1, 0], [0, 1, -1, 2, -2, 0], [0, 1, 1, 4, 4, 0], [0, 1, -1, 8, -8, 1]],
    dtype=torch.float64,
)
_INPUT = torch.kron(_BT, _BT).float()  # (36, 36): both sides of B^T d B at once
_OUTPUT = torch.kron(_AT, _AT).float()  # (16, 36): both sides of A^T m A


def winograd_weight(weight: torch.Tensor) -> torch.Tensor:
    """(K, C, 3, 3) conv weight -> (36, C, K) transformed weight ``G g G^T``, float32.

    Computed in float64 a few output channels at a time: the float64 transform of the whole
    640->256 weight and its reordered copy would be 90 MiB, left free in the heap the network's
    activations then have to share.
    """
    k, c = weight.shape[:2]
    u = torch.empty(36, c, k)
    step = max(1, WEIGHT_CHUNK_BYTES // (36 * c * 8))
    for k0 in range(0, k, step):
        part = torch.einsum("ai,kcij,bj->abck", _G, weight[k0 : k0 + step].detach().double(), _G)
        u[:, :, k0 : k0 + step] = part.reshape(36, c, -1)
    return u


def winograd_conv3x3(
    x: torch.Tensor | Sequence[torch.Tensor], u: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """``F.conv2d(x, weight, bias, padding=1)`` for float32 ``x`` (B, C, H, W) with H and W
    multiples of 4, from ``u = winograd_weight(weight)``; the result is channels-last.

    ``x`` may also be a sequence of maps of one size: the convolution of their channel
    concatenation, which is built a band at a time and never for the whole image.
    The image is done a band of tile rows at a time, each band padded on its own, so the
    transformed tiles (36 per 4x4 output tile and channel, 2.25x the input) never exist for the
    whole image: the extra memory stays near ``CHUNK_BYTES`` whatever the scan size.
    """
    images = [p.permute(0, 2, 3, 1) for p in ([x] if isinstance(x, torch.Tensor) else x)]  # (B, H, W, C)
    b, h, w, _ = images[0].shape
    c = sum(image.shape[3] for image in images)
    k = u.shape[2]
    rows, cols = h // 4, w // 4  # output tiles
    band = max(1, CHUNK_BYTES // (36 * b * cols * c * images[0].element_size()))
    out = images[0].new_empty(b, h, w, k)
    for r0 in range(0, rows, band):
        n = min(band, rows - r0)
        padded = _padded_band(images, 4 * r0 - 1, 4 * (r0 + n) + 1)  # (B, 4n + 2, W + 2, C)
        s_b, s_h, s_w, s_c = padded.stride()
        tiles = padded.as_strided((6, 6, b, n, cols, c), (s_h, s_w, s_b, 4 * s_h, 4 * s_w, s_c))
        v = torch.mm(_INPUT, tiles.reshape(36, -1)).view(36, b * n * cols, c)
        del padded, tiles  # each band's buffers go before the next band's are made
        m = torch.bmm(v, u)  # (36, tiles, K): the products, one matmul per tile position
        del v
        y = torch.mm(_OUTPUT, m.view(36, -1)).view(4, 4, b, n, cols, k)
        del m
        out[:, 4 * r0 : 4 * (r0 + n)] = y.permute(2, 3, 0, 4, 1, 5).reshape(b, 4 * n, w, k)
        del y
    if bias is not None:
        out.add_(bias)
    return out.permute(0, 3, 1, 2)


def _padded_band(images: Sequence[torch.Tensor], top: int, bottom: int) -> torch.Tensor:
    """Rows ``top`` to ``bottom`` (exclusive; at most one past each edge) of the channel
    concatenation of channels-last ``images`` (B, H, W, C_i), with zeros beyond the edges and one
    zero column either side."""
    b, h, w, _ = images[0].shape
    lo, hi = max(top, 0), min(bottom, h)
    if len(images) == 1:
        return F.pad(images[0][:, lo:hi], (0, 0, 1, 1, int(top < 0), int(bottom > h)))
    padded = images[0].new_empty(b, bottom - top, w + 2, sum(image.shape[3] for image in images))
    padded[:, :, 0] = 0
    padded[:, :, w + 1] = 0
    padded[:, : lo - top] = 0
    padded[:, hi - top :] = 0
    start = 0
    for image in images:
        padded[:, lo - top : hi - top, 1 : w + 1, start : start + image.shape[3]] = image[:, lo:hi]
        start += image.shape[3]
    return padded


def winograd_fits(conv: nn.Conv2d) -> bool:
    """A stride-1, padding-1, ungrouped 3x3 conv with at least ``MIN_CHANNELS`` inputs."""
    return (
        conv.in_channels >= MIN_CHANNELS
        and conv.kernel_size == (3, 3)
        and conv.stride == (1, 1)
        and conv.padding == (1, 1)
        and conv.dilation == (1, 1)
        and conv.groups == 1
    )


def use_winograd(conv: nn.Conv2d, x: torch.Tensor) -> bool:
    """``winograd_fits(conv)``, on a float32 map whose sides are multiples of 4, in CPU inference."""
    return (
        x.dtype == torch.float32
        and x.shape[2] % 4 == 0
        and x.shape[3] % 4 == 0
        and winograd_fits(conv)
        and cpu_inference(x)
    )
