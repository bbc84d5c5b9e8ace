"""ONNX export of the inference network: raw points of one scan in, per-point logits out.

Pre-processing is inside the graph: depth, spherical projection, pixel index, per-pixel point
count and mean (written as scatter-add / count), the eight encoder features, then the BN-folded
network. The number of points is a dynamic axis; the range image size is the preset's. The
graph expects the points the Segmenter keeps (finite, not all-zero); filter others beforehand.

Exported with the TorchScript-based exporter (``dynamo=False``) at opset 18, which maps the
per-pixel max onto ``ScatterElements(reduction="max")`` (see ``harpnext.model.mapping``).

ONNX has no atan2. The exporter's own decomposition reads the quadrant from ``x < 0`` and
``y > 0``, so a coordinate stored as an exact zero (common in scans kept at millimetre precision)
lands half a turn away: ``x = -0.0`` flips the angle by pi, ``y = +0.0`` with ``x < 0`` gives -pi
where ``torch.atan2`` gives +pi (column 0 against column W-1). :func:`_atan2_symbolic` replaces it
during export with one that reads the signs of zeros as IEEE atan2 does (``1 / v < 0``).

The exporter's ``scatter_reduce`` wraps each ``ScatterElements`` in an ``If`` for a rank-0 index,
whose branches differ in rank; onnxruntime then warns on every run that the max-pool's output
shape does not match. Our index is never rank 0, so :func:`_scatter_reduce_symbolic` writes the
``ScatterElements`` alone.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn
from torch.onnx import symbolic_helper

from harpnext.atomic import atomic_target
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import PointBatch
from harpnext.model.projection import point_depth, spherical_projection

OPSET = 18
#: torch's scatter_reduce names -> ONNX ScatterElements reductions (include_self=True only)
_REDUCTIONS = {"amax": "max", "amin": "min", "sum": "add", "prod": "mul"}


@symbolic_helper.parse_args("v", "i", "v", "v", "s", "b")
def _scatter_reduce_symbolic(
    g: Any, data: Any, dim: int, index: Any, src: Any, reduce: str, include_self: bool
) -> Any:
    """``scatter_reduce(dim, index, src, reduce, include_self=True)`` as one ``ScatterElements``."""
    if not include_self or reduce not in _REDUCTIONS:
        raise ValueError(f"scatter_reduce({reduce!r}, include_self={include_self}) has no ONNX form here")
    return g.op("ScatterElements", data, index, src, axis_i=dim, reduction_s=_REDUCTIONS[reduce])


def _atan2_symbolic(g: Any, y: Any, x: Any) -> Any:
    """ONNX ops for ``atan2(y, x)`` that agree with ``torch.atan2`` at signed zeros.

    ``atan(y / x)``, plus pi with the sign of ``y`` where ``x`` is negative or -0.0; ``1 / v < 0``
    is the sign bit of ``v`` (``1 / -0.0`` is -inf). 0/0 (a point on the z axis) gives 0.
    """

    def const(value: float) -> Any:
        return g.op("Constant", value_t=torch.tensor(value, dtype=torch.float32))

    zero, one, pi = const(0.0), const(1.0), const(math.pi)
    base = g.op("Atan", g.op("Div", y, x))
    base = g.op("Where", g.op("IsNaN", base), zero, base)
    x_negative = g.op("Less", g.op("Div", one, x), zero)
    y_negative = g.op("Less", g.op("Div", one, y), zero)
    half_turn = g.op("Where", y_negative, g.op("Neg", pi), pi)
    return g.op("Where", x_negative, g.op("Add", base, half_turn), base)


def graph_preprocess(points: torch.Tensor, model: HARPNeXt) -> PointBatch:
    """``harpnext.model.preprocess`` for one scan, in ops every ONNX runtime has (no bincount)."""
    preset = model.preset
    h, w = preset.height, preset.width
    points = points[:, :4]
    xyz = points[:, :3]
    depth = point_depth(xyz)
    rows, cols = spherical_projection(xyz, h, w, preset.fov_up, preset.fov_down, depth)
    pixel = rows * w + cols
    n = points.shape[0]
    ones = torch.ones_like(depth)
    count = torch.zeros(h * w, dtype=points.dtype).scatter_add(0, pixel, ones)
    sums = torch.zeros(h * w, 3, dtype=points.dtype).scatter_add(0, pixel.unsqueeze(1).expand(n, 3), xyz)
    mean = sums.index_select(0, pixel) / count.index_select(0, pixel).unsqueeze(1)
    features = torch.cat([points, depth.unsqueeze(1), xyz - mean], dim=1)
    return PointBatch(
        points=points,
        batch=torch.zeros_like(pixel),
        rows=rows,
        cols=cols,
        pixel=pixel,
        pixel_count=count,
        features=features,
        batch_size=1,
        height=h,
        width=w,
    )


class PointsToLogits(nn.Module):
    """(N, 4) float32 x, y, z, intensity -> (N, num_classes) float32 logits, for export."""

    def __init__(self, model: HARPNeXt):
        super().__init__()
        self.net = fold_batchnorm(model).float().eval()

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        batch = graph_preprocess(points, self.net)
        return self.net(batch, with_aux=False)["logits"]


def export_onnx(model: HARPNeXt, output: str | Path, *, example_points: int = 2048) -> Path:
    """Write ``model`` as an ONNX graph to ``output`` (atomically); returns the path.

    Input ``points`` (N, 4) float32, output ``logits`` (N, num_classes) float32, N dynamic.
    """
    graph = PointsToLogits(model.cpu().eval())
    from harpnext.bench.scangen import generate_scan

    example = torch.from_numpy(generate_scan(model.preset, num_points=example_points, seed=0))
    output = Path(output)
    symbolics: dict[str, Callable[..., Any]] = {
        "aten::atan2": _atan2_symbolic,
        "aten::scatter_reduce": cast(Callable[..., Any], _scatter_reduce_symbolic),
    }
    for name, symbolic in symbolics.items():
        torch.onnx.register_custom_op_symbolic(name, symbolic, OPSET)
    try:
        _export(graph, example, output)
    finally:
        for name in symbolics:
            torch.onnx.unregister_custom_op_symbolic(name, OPSET)
    return output


def _export(graph: nn.Module, example: torch.Tensor, output: Path) -> None:
    """``torch.onnx.export`` of ``graph`` traced on ``example``, written atomically to ``output``."""
    with atomic_target(output) as tmp, torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer notes about shape constants (the range image size)
        torch.onnx.export(
            graph,
            (example,),
            str(tmp),
            dynamo=False,
            opset_version=OPSET,
            input_names=["points"],
            output_names=["logits"],
            dynamic_axes={"points": {0: "num_points"}, "logits": {0: "num_points"}},
        )
