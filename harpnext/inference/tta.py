"""Test-time augmentation: several views of a scan through the network at once, probabilities fused.

A view is a rigid change of the points the range image sees differently: a mirror (of y: the image
flipped left to right; of x: flipped and the seam moved to the front), a rotation about z counted
in range-image columns, and a scale (depth and cluster features change, the pixels do not). A
rotation by half a column moves the pixel grid: points that shared a pixel (and its features) fall
into different pixels with other neighbours, which is where a range-image network's views differ
most. The network is not equivariant to any of them, so each view makes different mistakes.

The views' class probabilities are fused as a normalised geometric mean (the mean of their
log-probabilities, soft-maxed again): on the simulated drives it beats the arithmetic mean of the
probabilities by a little and keeps ``score`` and ``entropy`` a distribution over the classes.

The V views of a scan are concatenated and projected as batches of ``views_per_forward`` scans
(``Segmenter.probabilities``, one network call per chunk), the chunk chosen as the plain job's
batch would run: ``Segmenter.scans_per_forward`` when set, else one on the CPU (the pixel maps of
one scan dominate the peak there and a larger convolution batch gains nothing) and the job's batch
size on CUDA. So the peak memory of ``--tta N`` is that of the plain job, not N scans' worth. Every
view keeps the scan's point order, so view ``v``'s probabilities of point ``i`` sit in row
``v * N + i`` of its chunk; the chunks' log-probability sums accumulate on the device and are
fused back onto the original points there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from harpnext.errors import InputError
from harpnext.inference.segmenter import Prediction, Segmenter, _as_points, prediction_from_probabilities


@dataclass(frozen=True)
class View:
    """One augmentation: mirror y and/or x, then rotate about z by ``yaw_columns`` columns, then scale."""

    mirror_y: bool = False
    yaw_columns: float = 0.0  # rotation about z in columns of the range image (width W = one turn)
    scale: float = 1.0
    mirror_x: bool = False

    def matrix(self, width: int) -> torch.Tensor:
        """The (3, 3) float32 linear map of this view for a range image ``width`` columns wide."""
        yaw = 2.0 * math.pi * self.yaw_columns / width
        c, s = math.cos(yaw), math.sin(yaw)
        rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        signs = [-1.0 if self.mirror_x else 1.0, -1.0 if self.mirror_y else 1.0, 1.0]
        mirror = torch.diag(torch.tensor(signs, dtype=torch.float64))
        return (self.scale * rot @ mirror).float()


#: the views ``--tta N`` takes, first N in this order: identity, mirror of y, mirror of y half a column
#: off the pixel grid, mirror of x half a column off, then half a column, a 5 % shrink, a half turn
#: half a column off and a mirror of x (the best four of a per-view ablation on the simulated
#: drives, then the views that cost least; beyond four views the drives gain nothing more)
VIEWS: tuple[View, ...] = (
    View(),
    View(mirror_y=True),
    View(mirror_y=True, yaw_columns=0.5),
    View(mirror_x=True, yaw_columns=0.5),
    View(yaw_columns=0.5),
    View(scale=0.95),
    View(mirror_x=True, mirror_y=True, yaw_columns=0.5),
    View(mirror_x=True),
)
MAX_VIEWS = len(VIEWS)


def default_views(n: int, width: int | None = None) -> tuple[View, ...]:
    """The first ``n`` of ``VIEWS``; ``InputError`` unless 1 <= n <= ``MAX_VIEWS``.

    The views are given in range-image columns, so they fit any ``width`` (accepted for callers).
    """
    if not 1 <= n <= MAX_VIEWS:
        raise InputError(f"--tta takes 1 to {MAX_VIEWS} views; got {n}")
    return VIEWS[:n]


def view_points(points: torch.Tensor, views: Sequence[View], width: int) -> torch.Tensor:
    """(V * N, 4) points of every view concatenated in view order; intensity unchanged."""
    maps = torch.stack([v.matrix(width) for v in views]).to(points.device)  # (V, 3, 3)
    xyz = torch.einsum("vij,nj->vni", maps, points[:, :3])
    inten = points[:, 3:4].expand(len(views), -1, -1)
    return torch.cat([xyz, inten], dim=2).reshape(-1, 4)


def views_per_forward(segmenter: Segmenter, batch_size: int) -> int:
    """The views one network call takes: as many scans as the plain job's forward of ``batch_size``."""
    fixed = getattr(segmenter, "scans_per_forward", None)  # a stand-in segmenter may not set it
    if fixed:
        return int(fixed)
    return max(1, batch_size) if segmenter.device.type == "cuda" else 1


class AugmentedSegmenter:
    """A ``Segmenter`` run on several views of each scan, returning the fused probabilities.

    ``chunk`` views go through the network per call (default ``views_per_forward`` with the views
    as the batch: one on the CPU, all of them on CUDA); the result does not depend on it.
    """

    def __init__(self, segmenter: Segmenter, views: int | Sequence[View] = 4, *, chunk: int | None = None):
        self.segmenter = segmenter
        width = segmenter.preset.width
        self.views = default_views(views, width) if isinstance(views, int) else tuple(views)
        if not self.views:
            raise InputError("test-time augmentation needs at least one view")
        if chunk is not None and chunk < 1:
            raise InputError(f"views per network call must be at least 1; got {chunk}")
        self.chunk = chunk or views_per_forward(segmenter, len(self.views))

    @torch.inference_mode()
    def probabilities(self, scan: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """((N, C) fused probabilities of the views, (N,) valid mask) of one scan, on the device.

        The fusion is the soft-max of the mean log-probability over the views that kept the point
        (a normalised geometric mean); points no view kept get zeros.
        """
        seg = self.segmenter
        pts = _as_points(scan, 0).to(seg.device)
        n = pts.shape[0]
        if n == 0:
            return pts.new_zeros(0, seg.preset.num_classes), torch.zeros(0, dtype=torch.bool)
        total = torch.zeros(n, seg.preset.num_classes, dtype=torch.float32, device=pts.device)
        counts = torch.zeros(n, dtype=torch.long, device=pts.device)
        for first in range(0, len(self.views), self.chunk):
            chunk = self.views[first : first + self.chunk]
            sizes = torch.full((len(chunk),), n, dtype=torch.long)
            probs, valid = seg.probabilities(view_points(pts, chunk, seg.preset.width), sizes)
            logp = torch.log(probs.clamp_min(torch.finfo(torch.float32).tiny)) * valid.unsqueeze(1)
            total += logp.view(len(chunk), n, -1).sum(dim=0)
            counts += valid.view(len(chunk), n).sum(dim=0)
            del probs, valid, logp
        kept = counts > 0
        fused = torch.softmax(total / counts.clamp_min(1).unsqueeze(1).float(), dim=1)
        return fused * kept.unsqueeze(1), kept

    def predict(
        self, scans: Sequence[np.ndarray | torch.Tensor], *, uncertainty: bool = False
    ) -> list[Prediction]:
        """Like ``Segmenter.predict``: labels, scores (and entropy) from the fused probabilities."""
        out = []
        for scan in scans:
            probs, valid = self.probabilities(scan)
            out.append(prediction_from_probabilities(probs, valid, uncertainty=uncertainty))
        return out
