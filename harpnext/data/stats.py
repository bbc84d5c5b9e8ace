"""Per-file statistics (scan and point counts, class histogram) kept in each file's Parquet footer."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np


@dataclass
class SequenceStats:
    """Counts over the scans of one sequence file; ``histogram`` has one entry per class."""

    num_classes: int
    scans: int = 0
    points: int = 0
    labelled_scans: int = 0
    ignored: int = 0
    # None: zeros of num_classes, made in __post_init__ (a mutable default cannot be shared)
    histogram: np.ndarray = field(default=None)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        if self.histogram is None:
            self.histogram = np.zeros(self.num_classes, dtype=np.int64)

    def add(self, num_points: int, label_counts: np.ndarray | None) -> None:
        """Count one scan; ``label_counts`` is a 256-bin bincount of its labels (None if unlabelled)."""
        self.scans += 1
        self.points += int(num_points)
        if label_counts is not None:
            self.labelled_scans += 1
            self.histogram += label_counts[: self.num_classes]
            self.ignored += int(label_counts[255])

    def merge(self, other: SequenceStats) -> None:
        self.scans += other.scans
        self.points += other.points
        self.labelled_scans += other.labelled_scans
        self.ignored += other.ignored
        self.histogram += other.histogram

    def to_json(self) -> str:
        return json.dumps(
            {
                "scans": self.scans,
                "points": self.points,
                "labelled_scans": self.labelled_scans,
                "ignored": self.ignored,
                "histogram": [int(v) for v in self.histogram],
            }
        )

    @classmethod
    def from_json(cls, text: str | bytes, num_classes: int) -> SequenceStats:
        d = json.loads(text)
        hist = np.asarray(d["histogram"], dtype=np.int64)
        if hist.shape != (num_classes,):
            raise ValueError(f"histogram has {hist.size} classes, expected {num_classes}")
        return cls(
            num_classes=num_classes,
            scans=int(d["scans"]),
            points=int(d["points"]),
            labelled_scans=int(d["labelled_scans"]),
            ignored=int(d["ignored"]),
            histogram=hist,
        )

    def histogram_dict(self, class_names: tuple[str, ...] | list[str]) -> dict[str, int]:
        return {name: int(v) for name, v in zip(class_names, self.histogram, strict=False)}
