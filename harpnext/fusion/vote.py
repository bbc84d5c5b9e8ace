"""The vote: a scan's own probabilities plus its neighbours', weighted by range and gated by motion.

A neighbour's vote at a point is the mean probability of the neighbour scan's voxel nearest to it
(``VoxelVotes.nearest``), weighted by how much farther away the neighbour saw that place:
(neighbour's range / own range) ** ``range_power``, clipped to ``1/max_gain .. max_gain``. A range
image network labels a thing it sees whole, from a distance, better than one that fills its view
up close (measured on the simulated drives: this weighting gives 4x the gain of an equal vote).

Gates keep moving things in place:

* a point the scan itself calls movable (car, pedestrian, ...) takes only movable votes: where a car
  drove on, the scans before and after see road or nothing, and must not relabel it;
* a point farther than ``far_m`` takes only static votes, and none if the scan calls it movable:
  there a mover's place a second away is a few voxels, and movable votes cost far-range mIoU.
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


def _allowed(own_movable: torch.Tensor, vote_movable: torch.Tensor, far: torch.Tensor) -> torch.Tensor:
    """(J, N) bool: which votes a point takes (movable points movable votes; far points static ones)."""
    near = torch.where(own_movable, vote_movable, torch.ones_like(vote_movable))
    far_ok = ~vote_movable & ~own_movable
    return torch.where(far, far_ok, near)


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
) -> torch.Tensor:
    """(N, C) fused probabilities of a scan from its own ``own`` (N, C) and its neighbours' votes.

    ``movable`` (C,) bool marks the classes that may move; ``own_range`` (N,) is each point's
    distance to the sensor (None: no point counts as far). Rows of ``own`` that are all zero (points
    left out) stay zero.
    """
    if not neighbours:
        return own
    probs = torch.stack([nb.probs for nb in neighbours])  # (J, N, C)
    found = torch.stack([nb.found for nb in neighbours])
    ratio = torch.stack([nb.range_ratio for nb in neighbours])
    vote_movable = movable[probs.argmax(dim=2)] & found
    far = torch.zeros_like(found[0]) if own_range is None else own_range > far_m
    allowed = _allowed(movable[own.argmax(dim=1)], vote_movable, far)
    gain = ratio.clamp_min(1e-6).pow(-range_power).clamp(1.0 / max_gain, max_gain)
    weight = (found & allowed).float() * gain
    weight = weight * (own.sum(dim=1) > 0).float()  # points left out take no votes
    total = self_weight * own + (weight.unsqueeze(2) * probs).sum(dim=0)
    norm = (self_weight + weight.sum(dim=0)).unsqueeze(1)
    return total / norm
