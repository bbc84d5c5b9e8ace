"""Scoring a Segmenter against labelled scans: a whole dataset split, or any stream of (points, truth).

Every scan of the split is scored once, and only its own points: evaluation applies no augmentation,
so no interpolated point exists to be counted (the official code counts them, and scores only the
first 1/batch_size of the split). Points the network cannot take (non-finite, zero depth) get no
prediction; they are left out of the score and counted in ``unscored_points``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch.utils.data

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from harpnext.evaluation.metrics import ConfusionMeter, SegmentationScores

if TYPE_CHECKING:
    from harpnext.data import ScanDataset
    from harpnext.inference.segmenter import Segmenter

ScanPair = tuple[np.ndarray, np.ndarray]


@dataclass
class EvaluationReport:
    """Scores plus what they were computed over."""

    scores: SegmentationScores
    scans: int
    unscored_points: int
    seconds: float
    source: str
    extra: dict = field(default_factory=dict)
    #: every point of the scans, and those whose truth is no class (ignore_index): with
    #: ``unscored_points`` they place ``scores.points`` (scored = total - no truth - unscored)
    total_points: int = 0
    no_truth_points: int = 0

    def to_dict(self) -> dict:
        out = self.scores.to_dict()
        out.update(
            scans=self.scans,
            unscored_points=self.unscored_points,
            total_points=self.total_points,
            no_truth_points=self.no_truth_points,
            seconds=round(self.seconds, 3),
            source=self.source,
            **self.extra,
        )
        return out


class ScoreAccumulator:
    """Feeds predictions and truth of scans into a confusion matrix."""

    def __init__(self, num_classes: int, class_names: Sequence[str], ignore_index: int = 255):
        self.meter = ConfusionMeter(num_classes, ignore_index)
        self.class_names = tuple(class_names)
        self.ignore_index = ignore_index
        self.scans = 0
        self.unscored = 0
        self.total = 0
        self.no_truth = 0

    def add(self, truth: np.ndarray, pred: np.ndarray) -> None:
        truth = np.asarray(truth)
        pred = np.asarray(pred)
        if truth.shape != pred.shape:
            raise InputError(f"scan {self.scans}: {truth.size} truth labels for {pred.size} points")
        known = truth[truth != self.ignore_index]
        if known.size and int(known.max()) >= self.meter.num_classes:
            raise InputError(
                f"scan {self.scans}: truth label {int(known.max())} is not a class of "
                f"{', '.join(self.class_names[:3])}... ({self.meter.num_classes} classes, 255 = ignore)"
            )
        predicted = pred != self.ignore_index
        self.total += truth.size
        self.no_truth += truth.size - known.size
        self.unscored += int(np.count_nonzero(~predicted & (truth != self.ignore_index)))
        self.meter.update(truth.astype(np.int64), np.where(predicted, pred, 0).astype(np.int64), predicted)
        self.scans += 1

    def report(self, source: str, seconds: float, **extra: Any) -> EvaluationReport:
        """The scores so far, with what they were computed over."""
        scores = self.meter.scores(self.class_names)
        return EvaluationReport(
            scores, self.scans, self.unscored, seconds, source, extra, self.total, self.no_truth
        )


def evaluate_pairs(
    segmenter: Segmenter,
    pairs: Iterable[tuple[np.ndarray, np.ndarray]],
    batch_size: int = 4,
    source: str = "",
    on_scan: Callable[[int], None] | None = None,
) -> EvaluationReport:
    """Score ``segmenter`` on (points (N,4), truth (N,) uint8) pairs, ``batch_size`` scans per call."""
    acc = ScoreAccumulator(segmenter.preset.num_classes, segmenter.class_names, segmenter.preset.ignore_index)
    t0 = time.perf_counter()
    pending: list[tuple[np.ndarray, np.ndarray]] = []

    def flush() -> None:
        preds = segmenter.predict([p for p, _ in pending])
        for (_, truth), pred in zip(pending, preds, strict=False):
            acc.add(truth, pred.labels)
            if on_scan is not None:
                on_scan(acc.scans)
        pending.clear()

    for points, truth in pairs:
        pending.append((points, truth))
        if len(pending) >= batch_size:
            flush()
    if pending:
        flush()
    return acc.report(source, time.perf_counter() - t0)


def evaluate_labels(
    pairs: Iterable[tuple[np.ndarray, np.ndarray]],
    class_names: Sequence[str],
    ignore_index: int = 255,
    source: str = "",
) -> EvaluationReport:
    """Score labels already predicted (e.g. a labelled log) against truth; no network runs."""
    acc = ScoreAccumulator(len(class_names), class_names, ignore_index)
    t0 = time.perf_counter()
    for pred, truth in pairs:
        acc.add(truth, pred)
    return acc.report(source, time.perf_counter() - t0)


def _first(batch: list[ScanPair]) -> ScanPair:
    return batch[0]


def evaluate_dataset(
    segmenter: Segmenter,
    root: str | Path,
    split: str = "val",
    batch_size: int = 4,
    workers: int = 0,
    max_scans: int | None = None,
    on_scan: Callable[[int, int], None] | None = None,
) -> EvaluationReport:
    """Score ``segmenter`` on every scan of ``split`` of a dataset folder (``harpnext.data``)."""
    from torch.utils.data import DataLoader

    from harpnext.data import ScanDataset

    ds = ScanDataset(root, split)
    if ds.labelset.name != get_labelset(segmenter.preset.labelset).name:
        raise InputError(
            f"{root}: dataset label set {ds.labelset.name} does not match the weights' "
            f"({segmenter.preset.labelset}, preset {segmenter.preset.name})"
        )
    n = len(ds) if max_scans is None else min(len(ds), max_scans)
    if n == 0:
        raise InputError(f"{root}: split {split!r} has no scans")
    labelled = ds.manifest["splits"][split].get("labelled_scans", None)
    if labelled == 0:
        raise InputError(f"{root}: split {split!r} has no labels to score against")
    pairs: Iterator[ScanPair]
    if workers > 0:  # read Parquet in worker processes, in order
        reader: DataLoader[ScanPair] = DataLoader(
            _IndexedScans(ds, n), batch_size=1, num_workers=workers, collate_fn=_first
        )
        pairs = iter(reader)
    else:
        pairs = (ds[i] for i in range(n))
    report = evaluate_pairs(
        segmenter,
        pairs,
        batch_size,
        source=f"{root} [{split}]",
        on_scan=(lambda k: on_scan(k, n)) if on_scan else None,
    )
    report.extra["split"] = split
    return report


class _IndexedScans(torch.utils.data.Dataset[ScanPair]):
    """The first n scans of a ScanDataset as a map-style dataset (picklable for workers)."""

    def __init__(self, ds: ScanDataset, n: int):
        self.ds, self.n = ds, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> ScanPair:
        return self.ds[i]
