"""The sliding window: scans go in in log order, fused scans come out ``reach`` scans later.

Scan ``i`` is fused with the scans ``i +- d`` for each offset ``d`` (``neighbour_offsets``: spread
over a few seconds, since adjacent scans see nearly what the scan saw). It leaves the window when
scan ``i + reach`` has come in (``reach`` = the largest offset), or at ``finish`` (the end of a log
is fused with the scans that exist). Held at any time: the voxel votes of the scans from
``oldest waiting - reach`` to the newest, and the points of the scans still waiting; never the log.

Poses are 4x4 sensor-to-fixed-frame transforms. A scan without one (its TF chain broke) passes
through with its own probabilities and votes for no one; ``unposed`` counts them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from harpnext.errors import InputError
from harpnext.fusion.vote import Neighbour, fuse_votes
from harpnext.fusion.voxels import VoxelVotes

#: seconds to the neighbours each way, the first K taken (then sorted): ``--temporal 4`` fuses the
#: scans 0.5, 1, 2 and 3 s before and after
NEIGHBOUR_SECONDS = (0.5, 2.0, 1.0, 3.0, 0.2, 4.0, 1.5, 0.1)
MAX_NEIGHBOURS = len(NEIGHBOUR_SECONDS)


def neighbour_offsets(k: int, period_s: float) -> tuple[int, ...]:
    """The scan offsets (each way) of ``k`` neighbours for scans ``period_s`` seconds apart."""
    if not 1 <= k <= MAX_NEIGHBOURS:
        raise InputError(f"--temporal takes 1 to {MAX_NEIGHBOURS} neighbours each way; got {k}")
    if not period_s > 0:
        raise InputError(f"scans must be a positive time apart to fuse them; got {period_s} s")
    return tuple(sorted({max(1, round(s / period_s)) for s in NEIGHBOUR_SECONDS[:k]}))


@dataclass
class ScanVotes:
    """One scan as the window takes it: points, probabilities and pose, all on one device."""

    key: Hashable  # the caller's handle, handed back with the fused scan
    xyz: torch.Tensor  # (N, 3) float32 in the sensor frame
    probs: torch.Tensor  # (N, C) float32 class probabilities, zero rows for points left out
    valid: torch.Tensor  # (N,) bool points that have probabilities
    pose: np.ndarray | None  # (4, 4) sensor -> fixed frame, None when unknown


@dataclass
class FusedScan:
    """A scan out of the window."""

    key: Hashable
    probs: torch.Tensor  # (N, C) fused probabilities
    valid: torch.Tensor  # (N,) bool
    neighbours: int  # scans that voted (0: passed through unfused)


class TemporalFusion:
    """Fuses each scan with the scans ``offsets`` before and after it, streaming."""

    def __init__(
        self,
        offsets: Sequence[int],
        movable: torch.Tensor,
        *,
        radius: float = 0.3,
        self_weight: float = 1.0,
        max_gain: float = 4.0,
        range_power: float = 2.0,
        far_m: float = 30.0,
        movable_agreed: bool = False,
        flat: torch.Tensor | None = None,
        flat_gain: float = 0.25,
    ):
        if not offsets or min(offsets) < 1:
            raise InputError(f"neighbour offsets must be positive scan counts; got {list(offsets)}")
        self.offsets = tuple(sorted(set(offsets)))
        self.reach = self.offsets[-1]
        self.movable = movable
        self.radius = radius
        self.vote: dict[str, Any] = {
            "self_weight": self_weight,
            "max_gain": max_gain,
            "range_power": range_power,
            "far_m": far_m,
            "movable_agreed": movable_agreed,
            "flat": flat,
            "flat_gain": flat_gain,
        }
        self._count = 0
        self._votes: dict[int, tuple[VoxelVotes, np.ndarray]] = {}
        self._waiting: deque[tuple[int, ScanVotes]] = deque()
        self.unposed = 0  # scans that passed through for want of a pose

    @property
    def held(self) -> int:
        """Scans whose votes the window holds."""
        return len(self._votes)

    @property
    def waiting(self) -> int:
        """Scans in, not out yet."""
        return len(self._waiting)

    def push(self, scan: ScanVotes) -> list[FusedScan]:
        """Take the next scan of the log; return the scans now complete (oldest first)."""
        index = self._count
        self._count += 1
        if scan.pose is not None:
            keep = scan.valid
            votes = VoxelVotes.build(scan.xyz[keep], scan.probs[keep], self.radius)
            self._votes[index] = (votes, np.asarray(scan.pose, dtype=np.float64))
        self._waiting.append((index, scan))
        out = []
        while self._waiting and self._waiting[0][0] + self.reach <= index:
            out.append(self._emit())
        return out

    def finish(self) -> list[FusedScan]:
        """The scans still waiting, fused with the scans there are."""
        return [self._emit() for _ in range(len(self._waiting))]

    def _emit(self) -> FusedScan:
        index, scan = self._waiting.popleft()
        fused = self._fuse(index, scan)
        oldest = self._waiting[0][0] if self._waiting else self._count
        for j in [j for j in self._votes if j < oldest - self.reach]:
            del self._votes[j]
        return fused

    def _fuse(self, index: int, scan: ScanVotes) -> FusedScan:
        if scan.pose is None:
            self.unposed += 1
            return FusedScan(scan.key, scan.probs, scan.valid, 0)
        pose = np.asarray(scan.pose, dtype=np.float64)
        own_range = scan.xyz.float().norm(dim=1)
        neighbours = [
            self._neighbour(scan.xyz, own_range, pose, index + side * d, side * d)
            for d in self.offsets
            for side in (-1, 1)
            if index + side * d in self._votes
        ]
        probs = fuse_votes(scan.probs, neighbours, self.movable, own_range, **self.vote)
        return FusedScan(scan.key, probs, scan.valid, len(neighbours))

    def _neighbour(
        self, xyz: torch.Tensor, own_range: torch.Tensor, pose: np.ndarray, j: int, step: int
    ) -> Neighbour:
        """Scan ``j``'s votes at the points ``xyz`` (brought into scan ``j``'s frame); ``step``: j - i."""
        side, offset = (1 if step > 0 else -1), abs(step)
        votes, pose_j = self._votes[j]
        rel = torch.as_tensor(np.linalg.inv(pose_j) @ pose, dtype=torch.float32, device=xyz.device)
        index, _ = votes.nearest(xyz.float() @ rel[:3, :3].T + rel[:3, 3], self.radius)
        found = index >= 0
        at = index.clamp_min(0)
        if votes.keys.numel() == 0:
            return Neighbour(
                votes.probs.new_zeros(xyz.shape[0], votes.probs.shape[1]), found, own_range, side, offset
            )
        ratio = own_range / votes.range[at].clamp_min(1e-3)
        return Neighbour(votes.probs[at], found, ratio, side, offset)
