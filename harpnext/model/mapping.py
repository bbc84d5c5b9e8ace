"""Point <-> pixel feature maps with native torch scatter/gather (no torch_scatter, no sparse tensors).

Pixel maps are (B, C, H, W) tensors stored channels-last (the memory of a (B, H, W, C) array): a
per-pixel row of C features is contiguous, so scattering points into a map and gathering them
back are plain row operations with no layout copy, and the convolutions (oneDNN on the CPU, cuDNN
on CUDA) run channels-last natively. Points index a map with the linear pixel index of
``PointBatch.pixel_at_stride``. Empty pixels read as zero.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import torch
import torch.nn.functional as F

from harpnext.model.pixel_max import layered_max
from harpnext.model.preprocess import PointBatch

# index_reduce is marked beta but is stable in practice (CPU and CUDA kernels since torch 1.13, with
# autograd); it takes the 1-D point->pixel index directly and runs ~4x faster than an expanded-index
# scatter_reduce on the CPU. Silence only its "beta" notice.
warnings.filterwarnings("ignore", message=r"index_reduce\(\) is in beta", category=UserWarning)


def points_to_pixels(
    features: torch.Tensor,
    pixel: torch.Tensor,
    batch_size: int,
    height: int,
    width: int,
    *,
    nonnegative: bool = False,
) -> torch.Tensor:
    """Per-pixel max of point features -> (B, C, H, W) channels-last, zero where no point falls.

    The map starts from the dtype's lowest value and the reduction includes it, then untouched
    pixels are set to zero: the same result as a zero-initialised ``include_self=False`` max.
    ``index_reduce`` with the 1-D index is the fast path; under ONNX export the same reduction is
    written as ``scatter_reduce``, which the exporter maps onto ``ScatterElements(max)``, and
    under ``torch.compile`` too (Inductor lowers it; tracing ``index_reduce`` printed its C++
    "beta" warning past the Python filter). With ``nonnegative`` (features after a ReLU) the map
    simply starts from zero, which gives the same result without the masking pass.
    ``points_to_pixels_at_stride`` takes the layered max of the CPU inference path instead.
    """
    n, c = features.shape
    lowest = 0.0 if nonnegative else torch.finfo(features.dtype).min
    flat = features.new_full((batch_size * height * width, c), lowest)
    if torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling():
        index = pixel.unsqueeze(1).expand(n, c)
        flat = flat.scatter_reduce(0, index, features, reduce="amax", include_self=True)
    else:
        flat = flat.index_reduce(0, pixel, features, "amax", include_self=True)
    if not nonnegative:
        flat = flat.masked_fill(flat == lowest, 0.0)
    return flat.view(batch_size, height, width, c).permute(0, 3, 1, 2)


def points_to_pixels_at_stride(
    features: torch.Tensor, batch: PointBatch, stride: int, *, nonnegative: bool = False
) -> torch.Tensor:
    """Per-pixel max of point features on the range image downsampled by ``stride``.

    Where the layered max runs (``PointBatch.max_layers``, same result as ``index_reduce``), a map
    of non-negative features at a stride that divides the image is the ``max_pool2d`` of the
    full-resolution map: a coarse pixel's max is the max over its fine pixels, and an empty fine
    pixel's 0 changes no max of non-negative values. Elsewhere it is ``points_to_pixels`` at the
    stride's pixel index.
    """
    b, h, w = batch.batch_size, batch.height, batch.width
    layers = batch.max_layers(features)
    if layers is not None and (stride == 1 or (nonnegative and h % stride == 0 and w % stride == 0)):
        flat = layered_max(features, layers, b * h * w)
        full = flat.view(b, h, w, features.shape[1]).permute(0, 3, 1, 2)
        if stride == 1:
            return full
        return F.max_pool2d(full, stride).contiguous(memory_format=torch.channels_last)
    pixel = batch.pixel_at_stride(stride)
    return points_to_pixels(features, pixel, b, h // stride, w // stride, nonnegative=nonnegative)


def pixels_to_points(pixels: torch.Tensor, pixel: torch.Tensor) -> torch.Tensor:
    """Gather a (B, C, H, W) map at each point's linear pixel index -> (N, C).

    A channels-last map flattens to (B*H*W, C) as a view; any other layout is copied once.
    ``index_select`` (backward: index_add) rather than advanced indexing, whose backward is not
    deterministic on the CPU.
    """
    b, c, h, w = pixels.shape
    return pixels.permute(0, 2, 3, 1).reshape(b * h * w, c).index_select(0, pixel)


class PixelGather(NamedTuple):
    """The rows of a (B, C, H, W) map at each point's linear pixel index, not yet gathered.

    ``pixels_to_points(pixels, pixel)`` is the (N, C) tensor this stands for. A layer that is
    linear per row may apply itself to the map's B*H*W rows first and gather its output, which
    is the same function and cheaper whenever the map has fewer pixels than there are points.
    """

    pixels: torch.Tensor
    pixel: torch.Tensor
