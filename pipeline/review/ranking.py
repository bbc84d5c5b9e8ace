"""Which scans an annotator should correct first: the ``--review K`` rankings.

Every ranking works on one :class:`ScanSummary` per scan (a few numbers and one value per class,
so a whole log's summaries stay small):

- ``score``: lowest mean score first (ties: larger low-score share, then log order);
- ``entropy``: highest mean softmax entropy first; needs a log labelled with ``--uncertainty``
  (the per-point ``entropy`` field), since the score alone is the top class's probability only;
- ``balanced``: a class-balanced pick. A scan's uncertain mass of a predicted class is the sum of
  ``1 - score`` over its points of that class, divided by the class's mass over the whole log, so
  every predicted class counts the same whatever its size; scans are then taken greedily by the
  gain in ``sum over classes of sqrt(covered share)``, which favours the classes the scans picked
  so far cover least (rare classes are not drowned by road and vegetation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError
from pipeline.label.uncertainty import scan_uncertainty

RANKINGS = ("score", "entropy", "balanced")
DEFAULT_RANKING = "score"
_MASS_FLOOR = 0.01  # a class's log-wide mass is at least this share of the mean class's (noise guard)


@dataclass(frozen=True)
class ScanSummary:
    """What the rankings know of one scan: its place in the log and how unsure the network was."""

    seq: int  # position in the log's frame order
    log_time_ns: int
    mean_score: float
    low_score_share: float
    mean_entropy: float | None  # over the labelled points; None when the log has no entropy field
    class_mass: np.ndarray  # (C,) float64: sum of 1 - score over the points predicted as each class


def summarise(
    seq: int,
    log_time_ns: int,
    labels: np.ndarray,
    scores: np.ndarray,
    entropy: np.ndarray | None,
    classes: int,
    threshold: float,
) -> ScanSummary:
    """The summary of one labelled scan (ignored points, label 255, count nowhere)."""
    labels = np.asarray(labels)
    keep = labels != IGNORE_INDEX
    mean, low = scan_uncertainty(labels, scores, threshold)
    doubt = 1.0 - np.asarray(scores, dtype=np.float64)[keep]
    mass = np.bincount(labels[keep].astype(np.int64), weights=doubt, minlength=classes)[:classes]
    ent = None
    if entropy is not None:
        e = np.asarray(entropy, dtype=np.float64)[keep]
        ent = float(e.mean()) if e.size else 1.0
    return ScanSummary(seq, log_time_ns, mean, low, ent, mass)


def rank(scans: list[ScanSummary], k: int, ranking: str = DEFAULT_RANKING) -> list[ScanSummary]:
    """The ``k`` scans to review first under ``ranking``, in review order."""
    if ranking not in RANKINGS:
        raise InputError(f"unknown ranking {ranking!r}; choose {', '.join(RANKINGS)}")
    if ranking == "score":
        return sorted(scans, key=lambda s: (s.mean_score, -s.low_score_share, s.seq))[:k]
    if ranking == "entropy":
        if any(s.mean_entropy is None for s in scans):
            raise InputError("ranking by entropy needs a log labelled with --uncertainty (no entropy field)")
        return sorted(scans, key=lambda s: (-(s.mean_entropy or 0.0), s.mean_score, s.seq))[:k]
    return [scans[i] for i in balanced_order(np.stack([s.class_mass for s in scans]), k)] if scans else []


def balanced_order(mass: np.ndarray, k: int) -> list[int]:
    """Greedy class-balanced pick of ``k`` rows of ``mass`` (scans x classes uncertain mass).

    Each class's column is divided by its total (floored), so a row holds the share of each class's
    uncertain mass the scan covers; each step takes the row with the largest gain in
    ``sum(sqrt(covered))`` (ties: the earlier scan)."""
    total = mass.sum(axis=0)
    present = total > 0
    floor = _MASS_FLOOR * float(total[present].mean()) if present.any() else 1.0
    share = mass / np.maximum(total, floor)
    covered = np.zeros(mass.shape[1])
    chosen: list[int] = []
    free = np.ones(len(mass), dtype=bool)
    for _ in range(min(k, len(mass))):
        gain = (np.sqrt(covered + share) - np.sqrt(covered)).sum(axis=1)
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        covered += share[best]
    return chosen
