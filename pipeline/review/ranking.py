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

``spread`` (any ranking) cuts the log into ``k`` stretches of consecutive scans, as equal in count
as they divide, and takes at most one scan from each: the ranking's first there. At 10 Hz
neighbouring scans are near copies of each other, and the most uncertain ones come in runs (one
hard scene seen for a second), so without it the ``k`` scans are often one scene ``k`` times.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError
from pipeline.label.uncertainty import scan_uncertainty

RANKINGS = ("score", "entropy", "balanced")
DEFAULT_RANKING = "score"
#: ``export --review`` spreads its picks over the log unless told not to: on the simulated VLP-16
#: drives of ``benchmarks/loop.py`` the spread ``score`` scans fine-tuned to within 1.1 points of
#: random ones (44.7 / 53.0 against 45.8 / 53.1 %), the unspread ones to 32.5 / 53.1 %
DEFAULT_SPREAD = True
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


#: review order of the sorted rankings: most uncertain first, then the earlier scan
_SORT_KEYS: dict[str, Callable[[ScanSummary], tuple[float, ...]]] = {
    "score": lambda s: (s.mean_score, -s.low_score_share, s.seq),
    "entropy": lambda s: (-(s.mean_entropy or 0.0), s.mean_score, s.seq),
}


def rank(
    scans: list[ScanSummary], k: int, ranking: str = DEFAULT_RANKING, *, spread: bool = False
) -> list[ScanSummary]:
    """The ``k`` scans to review first under ``ranking``, in review order; with ``spread``, at most
    one from each of ``k`` stretches of the log (see the module docstring)."""
    if ranking not in RANKINGS:
        raise InputError(f"unknown ranking {ranking!r}; choose {', '.join(RANKINGS)}")
    group = stretches([s.seq for s in scans], k) if spread else None
    if ranking == "balanced":
        mass = np.stack([s.class_mass for s in scans]) if scans else np.zeros((0, 0))
        return [scans[i] for i in balanced_order(mass, k, group)]
    if ranking == "entropy" and any(s.mean_entropy is None for s in scans):
        raise InputError("ranking by entropy needs a log labelled with --uncertainty (no entropy field)")
    key = _SORT_KEYS[ranking]
    order = sorted(range(len(scans)), key=lambda i: key(scans[i]))
    return [scans[i] for i in first_per_group(order, k, group)]


def stretches(seqs: list[int], k: int) -> np.ndarray:
    """For each scan (by its ``seq``), which of ``k`` stretches of consecutive scans of the log it is in."""
    position = np.argsort(np.argsort(np.asarray(seqs, dtype=np.int64), kind="stable"), kind="stable")
    return position * max(k, 1) // max(len(seqs), 1)


def first_per_group(order: list[int], k: int, group: np.ndarray | None) -> list[int]:
    """The first ``k`` of ``order``, skipping any whose group (None: no groups) is already taken."""
    if group is None:
        return order[:k]
    taken: set[int] = set()
    chosen: list[int] = []
    for i in order:
        if int(group[i]) not in taken and len(chosen) < k:
            taken.add(int(group[i]))
            chosen.append(i)
    return chosen


def balanced_order(mass: np.ndarray, k: int, group: np.ndarray | None = None) -> list[int]:
    """Greedy class-balanced pick of ``k`` rows of ``mass`` (scans x classes uncertain mass).

    Each class's column is divided by its total (floored), so a row holds the share of each class's
    uncertain mass the scan covers; each step takes the row with the largest gain in
    ``sum(sqrt(covered))`` (ties: the earlier scan). With ``group`` (a group id per row), a pick
    takes its whole group out of the running."""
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
        if not free[best]:
            break
        chosen.append(best)
        free[best] = False
        if group is not None:
            free[group == group[best]] = False
        covered += share[best]
    return chosen
