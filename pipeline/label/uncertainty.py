"""How sure the network was about a scan: mean score and the share of points below a threshold.

Both are taken over the points the network labelled (label != 255); a scan with none scores 0 and a
low-score share of 1, so it sorts first for review. Ranking scans by mean score puts the ones an
annotator should look at first at the top.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX

LOW_SCORE_THRESHOLD = 0.5


@dataclass(frozen=True)
class ScanUncertainty:
    """One scan's summary: where it is in the log and how sure the network was."""

    topic: str
    log_time_ns: int
    mean_score: float
    low_score_share: float


def scan_uncertainty(
    labels: np.ndarray, scores: np.ndarray, threshold: float = LOW_SCORE_THRESHOLD
) -> tuple[float, float]:
    """(mean score, share of points with score < threshold) over the labelled points of one scan."""
    keep = np.asarray(labels) != IGNORE_INDEX
    n = int(np.count_nonzero(keep))
    if n == 0:
        return 0.0, 1.0
    s = np.asarray(scores, dtype=np.float32)[keep]
    return float(s.mean(dtype=np.float64)), float(np.count_nonzero(s < threshold) / n)


def review_order(scans: list[ScanUncertainty]) -> list[ScanUncertainty]:
    """Scans by mean score, lowest first (ties: larger low-score share first, then log time)."""
    return sorted(scans, key=lambda s: (s.mean_score, -s.low_score_share, s.log_time_ns))


def uncertainty_json(scans: list[ScanUncertainty], threshold: float) -> str:
    """The ``harpnext`` metadata value: ``{"threshold", "columns", "topics": {topic: [[...], ...]}}``."""
    topics: dict[str, list] = {}
    for s in scans:
        topics.setdefault(s.topic, []).append(
            [s.log_time_ns, round(s.mean_score, 5), round(s.low_score_share, 5)]
        )
    return json.dumps(
        {
            "threshold": threshold,
            "columns": ["log_time_ns", "mean_score", "low_score_share"],
            "topics": topics,
        },
        separators=(",", ":"),
    )


def parse_uncertainty(text: str | None) -> list[ScanUncertainty]:
    """The scans of an ``uncertainty`` metadata value ([] for a missing or unreadable one)."""
    if not text:
        return []
    try:
        data = json.loads(text)
        return [
            ScanUncertainty(topic, int(row[0]), float(row[1]), float(row[2]))
            for topic, rows in data.get("topics", {}).items()
            for row in rows
        ]
    except (ValueError, TypeError, KeyError, IndexError, AttributeError):
        return []
