"""The vote: a scan's own probabilities plus its neighbours', weighted by range and gated by motion.

A neighbour's vote at a point is the mean probability of the neighbour scan's voxel nearest to it
(``VoxelVotes.nearest``), weighted by how much closer the neighbour saw that place
(own range / neighbour's range, clipped to ``1/max_gain .. max_gain``): a far, sparse point takes
the labels of scans that passed it closer.

Gates keep moving things in place:

* a point the scan itself calls movable (car, pedestrian, ...) takes only movable votes: where a car
  drove on, the scans before and after see road or nothing, and must not relabel it;
* a point the scan calls static takes a movable vote only if scans on both sides of it in time say
  movable there (a parked car), not one side only (the trail a moving car leaves behind or the
  place it is about to reach). A side with no scan in the window (the ends of a log) agrees.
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


def _both_sides(movable_vote: torch.Tensor, sides: torch.Tensor) -> torch.Tensor:
    """(N,) bool: a movable vote from an earlier and from a later scan (a missing side agrees)."""
    agree = torch.ones(movable_vote.shape[1], dtype=torch.bool, device=movable_vote.device)
    for side in (-1, 1):
        on_side = sides == side
        if bool(on_side.any()):
            agree &= movable_vote[on_side].any(dim=0)
    return agree


def fuse_votes(
    own: torch.Tensor,
    neighbours: Sequence[Neighbour],
    movable: torch.Tensor,
    *,
    self_weight: float = 1.0,
    max_gain: float = 2.0,
) -> torch.Tensor:
    """(N, C) fused probabilities of a scan from its own ``own`` (N, C) and its neighbours' votes.

    ``movable`` (C,) bool marks the classes that may move. Rows of ``own`` that are all zero
    (points left out) stay zero.
    """
    if not neighbours:
        return own
    probs = torch.stack([nb.probs for nb in neighbours])  # (J, N, C)
    found = torch.stack([nb.found for nb in neighbours])
    ratio = torch.stack([nb.range_ratio for nb in neighbours])
    sides = torch.tensor([nb.side for nb in neighbours], device=own.device)
    own_movable = movable[own.argmax(dim=1)]
    vote_movable = movable[probs.argmax(dim=2)] & found
    allowed = torch.where(own_movable, vote_movable, ~vote_movable | _both_sides(vote_movable, sides))
    weight = (found & allowed).float() * ratio.clamp(1.0 / max_gain, max_gain)
    weight = weight * (own.sum(dim=1) > 0).float()  # points left out take no votes
    total = self_weight * own + (weight.unsqueeze(2) * probs).sum(dim=0)
    norm = (self_weight + weight.sum(dim=0)).unsqueeze(1)
    return total / norm
