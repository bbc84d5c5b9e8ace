"""ONNX export of the inference network: raw points of one scan in, per-point logits out.

Pre-processing is inside the graph: depth, spherical projection, pixel index, per-pixel point
count and mean (written as scatter-add / count), the eight encoder features, then the BN-folded
network. The number of points is a dynamic axis; the range image size is the preset's. The
graph expects the points the Segmenter keeps (finite, not all-zero); filter others beforehand.

Exported with the TorchScript-based exporter (``dynamo=False``) at opset 18, which maps the
per-pixel max onto ``ScatterElements(reduction="max")`` (see ``harpnext.model.mapping``).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

from harpnext.atomic import atomic_target
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import PointBatch
from harpnext.model.projection import point_depth, spherical_projection

OPSET = 18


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
    return output
