"""Semantic-segmentation metrics: a confusion matrix and the IoU figures derived from it.

The confusion matrix is accumulated with one ``bincount`` over linearised (truth, prediction) keys, so
it is exact, order independent and cheap on any device. Rows are truth, columns prediction.
A class absent from both truth and prediction has no IoU (``None``); the mIoU averages the classes
that have one, which is what the benchmarks' evaluation scripts do on a whole split.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

IGNORE_INDEX = 255


def confusion_matrix(
    truth: torch.Tensor | np.ndarray,
    pred: torch.Tensor | np.ndarray,
    num_classes: int,
    ignore_index: int = IGNORE_INDEX,
    mask: torch.Tensor | np.ndarray | None = None,
) -> torch.Tensor:
    """(C, C) int64 counts ``m[t, p]`` over the points whose truth is a class (not ``ignore_index``).

    ``mask`` (bool, same length) keeps only the points where it is true (e.g. original, not
    interpolated, points). Predictions outside 0..C-1 count as wrong for their truth class but add to
    no column; they raise rather than corrupt the matrix silently.
    """
    truth = torch.as_tensor(truth).reshape(-1).long()
    pred = torch.as_tensor(pred).reshape(-1).long().to(truth.device)
    if truth.shape != pred.shape:
        raise ValueError(f"truth has {truth.numel()} values, prediction {pred.numel()}")
    keep = truth != ignore_index
    if mask is not None:
        keep &= torch.as_tensor(mask).reshape(-1).to(truth.device, torch.bool)
    truth, pred = truth[keep], pred[keep]
    if truth.numel() and (int(truth.min()) < 0 or int(truth.max()) >= num_classes):
        raise ValueError(f"truth labels must be in 0..{num_classes - 1} or {ignore_index}")
    if pred.numel() and (int(pred.min()) < 0 or int(pred.max()) >= num_classes):
        raise ValueError(f"predicted labels must be in 0..{num_classes - 1}")
    keys = truth * num_classes + pred
    return torch.bincount(keys, minlength=num_classes * num_classes).reshape(num_classes, num_classes).cpu()


@dataclass
class SegmentationScores:
    """Scores of one confusion matrix. IoU and accuracy are fractions in 0..1."""

    miou: float | None
    oacc: float | None
    iou: list[float | None]
    class_names: tuple[str, ...]
    points: int

    def __post_init__(self) -> None:
        if len(self.iou) != len(self.class_names):
            raise ValueError(f"{len(self.iou)} IoU values for {len(self.class_names)} class names")

    def to_dict(self) -> dict:
        """JSON-ready: ``miou``, ``oacc``, ``iou`` as {class name: IoU or None}, ``points``."""
        return {
            "miou": self.miou,
            "oacc": self.oacc,
            "iou": dict(zip(self.class_names, self.iou, strict=True)),
            "points": self.points,
        }


def scores_from_confusion(
    matrix: torch.Tensor | np.ndarray, class_names: Sequence[str] | None = None
) -> SegmentationScores:
    """IoU per class, mIoU over classes present in truth or prediction, overall accuracy."""
    m = torch.as_tensor(matrix).double()
    c = m.shape[0]
    tp = torch.diagonal(m)
    fp = m.sum(0) - tp
    fn = m.sum(1) - tp
    union = tp + fp + fn
    iou: list[float | None] = [float(tp[i] / union[i]) if union[i] > 0 else None for i in range(c)]
    present = [v for v in iou if v is not None]
    total = float(m.sum())
    names = tuple(class_names) if class_names is not None else tuple(str(i) for i in range(c))
    return SegmentationScores(
        miou=float(np.mean(present)) if present else None,
        oacc=float(tp.sum() / total) if total > 0 else None,
        iou=iou,
        class_names=names,
        points=int(total),
    )


class ConfusionMeter:
    """Accumulates a confusion matrix over batches (on CPU, int64)."""

    def __init__(self, num_classes: int, ignore_index: int = IGNORE_INDEX):
        self.num_classes = num_classes
        self.ignore_index = ignore_index
        self.matrix = torch.zeros(num_classes, num_classes, dtype=torch.int64)

    def update(
        self,
        truth: torch.Tensor | np.ndarray,
        pred: torch.Tensor | np.ndarray,
        mask: torch.Tensor | np.ndarray | None = None,
    ) -> None:
        """Add the (truth, prediction) counts of one batch of points (``mask``: the points to count)."""
        self.matrix += confusion_matrix(truth, pred, self.num_classes, self.ignore_index, mask)

    def merge(self, other: torch.Tensor) -> None:
        """Add a matrix gathered from elsewhere (another worker or rank)."""
        self.matrix += torch.as_tensor(other, dtype=torch.int64).cpu()

    def scores(self, class_names: Sequence[str] | None = None) -> SegmentationScores:
        return scores_from_confusion(self.matrix, class_names)


#: the paper's column headings where a class name is long (Table II, nuScenes)
ABBREVIATIONS = {"construction_vehicle": "const. veh.", "driveable_surface": "driv. surf."}


def format_iou_table(scores: SegmentationScores, title: str = "HARP-NeXt") -> str:
    """The paper's Table II layout (method | mIoU % | one column per class), as fixed-width text."""
    names = ["mIoU"] + [ABBREVIATIONS.get(n, n.replace("_", " ")) for n in scores.class_names]
    values = [scores.miou, *list(scores.iou)]
    cells = ["-" if v is None else f"{100 * v:.1f}" for v in values]
    width = [max(len(n), len(v)) for n, v in zip(names, cells, strict=True)]
    first = max(len("Method"), len(title))
    head = "Method".ljust(first) + " | " + " | ".join(n.rjust(w) for n, w in zip(names, width, strict=True))
    rule = "-" * first + "-+-" + "-+-".join("-" * w for w in width)
    row = title.ljust(first) + " | " + " | ".join(v.rjust(w) for v, w in zip(cells, width, strict=True))
    return "\n".join([head, rule, row])
