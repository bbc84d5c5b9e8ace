"""The vote: a scan's own probabilities plus its neighbours', weighted by range and gated by motion.

A neighbour's vote at a point is the mean probability of the neighbour scan's voxel nearest to it
(``VoxelVotes.nearest``), weighted by how much farther away the neighbour saw that place:
(neighbour's range / own range) ** ``range_power``, clipped to ``1/max_gain .. max_gain``. A range
image network labels a thing it sees whole, from a distance, better than one that fills its view
up close (measured on the simulated drives: this weighting gives 4x the gain of an equal vote).
Flat ground is the other way round: a kerb or a road's edge is sharpest from close by, and votes
from farther cost those classes IoU; a vote for a ``flat`` class weighs at most ``flat_gain``
(on the simulated drives of seeds 1-3, 0.25 took ``--temporal 4`` from +2.55 to +4.02 mIoU).

Gates keep moving things in place:

* a point the scan itself calls movable (car, pedestrian, ...) takes only movable votes: where a car
  drove on, the scans before and after see road or nothing, and must not relabel it;
* a point farther than ``far_m`` takes only static votes, and none if the scan calls it movable:
  there a mover's place a second away is a few voxels, and movable votes cost far-range mIoU;
* with ``movable_agreed`` (off by default), a movable vote counts only where the scan as far the
  other way agrees with it (same offset, other side, the same class): a thing at rest looks the same
  before and after, but where a mover is, the earlier scan saw the part ahead of what is there now
  and the later one the part behind (a truck's cab, then its trailer), or the road; one-sided (the
  ends of a log) it does not count. On the simulated drives (``benchmarks/quality.py --rows
  two-sided``) it keeps every movable class within 1 IoU point of the plain job, where the default
  loses up to 9.6 on one seed, but it also gives up 40 % of the gain (+2.42 mIoU against +4.02 on
  seeds 1-3): the one-sided votes that smear a truck into its trailer are the ones that fix a
  motorcycle's flickering label.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch


@dataclass
class Neighbour:
    """One neighbour scan's votes at the points of the scan being fused."""

    probs: torch.Tensor  # (N, C) mean probabilities of the nearest voxel (rows without one: any)
    found: torch.Tensor  # (N,) bool: a voxel within the radius
    range_ratio: torch.Tensor  # (N,) own range / the voxel's range
    side: int  # -1: an earlier scan, +1: a later one
    offset: int = 0  # scans away (votes of one offset on both sides are checked against each other)


def _allowed(own_movable: torch.Tensor, vote_movable: torch.Tensor, far: torch.Tensor) -> torch.Tensor:
    """(J, N) bool: which votes a point takes (movable points movable votes; far points static ones)."""
    near = torch.where(own_movable, vote_movable, torch.ones_like(vote_movable))
    far_ok = ~vote_movable & ~own_movable
    return torch.where(far, far_ok, near)


def _agreed(neighbours: Sequence[Neighbour], labels: torch.Tensor, found: torch.Tensor) -> torch.Tensor:
    """(J, N) bool: the neighbour as far the other way found the same class there (False without one)."""
    at = {(nb.offset, nb.side): j for j, nb in enumerate(neighbours)}
    partner = torch.tensor([at.get((nb.offset, -nb.side), -1) for nb in neighbours], device=labels.device)
    other = partner.clamp_min(0)
    return (partner >= 0).unsqueeze(1) & found[other] & (labels[other] == labels)


def fuse_votes(
    own: torch.Tensor,
    neighbours: Sequence[Neighbour],
    movable: torch.Tensor,
    own_range: torch.Tensor | None = None,
    *,
    self_weight: float = 1.0,
    max_gain: float = 4.0,
    range_power: float = 2.0,
    far_m: float = 30.0,
    movable_agreed: bool = False,
    flat: torch.Tensor | None = None,
    flat_gain: float = 0.25,
) -> torch.Tensor:
    """(N, C) fused probabilities of a scan from its own ``own`` (N, C) and its neighbours' votes.

    ``movable`` (C,) bool marks the classes that may move; ``own_range`` (N,) is each point's
    distance to the sensor (None: no point counts as far). Rows of ``own`` that are all zero (points
    left out) stay zero. ``movable_agreed``: movable votes count only where both sides agree (above).
    ``flat`` (C,) bool marks flat ground, whose votes weigh at most ``flat_gain`` (None: no cap).
    """
    if not neighbours:
        return own
    probs = torch.stack([nb.probs for nb in neighbours])  # (J, N, C)
    found = torch.stack([nb.found for nb in neighbours])
    ratio = torch.stack([nb.range_ratio for nb in neighbours])
    labels = probs.argmax(dim=2)
    vote_movable = movable[labels] & found
    far = torch.zeros_like(found[0]) if own_range is None else own_range > far_m
    allowed = _allowed(movable[own.argmax(dim=1)], vote_movable, far)
    if movable_agreed:
        allowed = allowed & (~vote_movable | _agreed(neighbours, labels, found))
    gain = ratio.clamp_min(1e-6).pow(-range_power).clamp(1.0 / max_gain, max_gain)
    if flat is not None:
        gain = torch.where(flat[labels], gain.clamp_max(flat_gain), gain)
    weight = (found & allowed).float() * gain
    weight = weight * (own.sum(dim=1) > 0).float()  # points left out take no votes
    total = self_weight * own + (weight.unsqueeze(2) * probs).sum(dim=0)
    norm = (self_weight + weight.sum(dim=0)).unsqueeze(1)
    return total / norm
