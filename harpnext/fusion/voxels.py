"""A scan's class probabilities in a sorted voxel hash, looked up by the points of another scan.

Building: the points' voxel coordinates are packed into one int64 key (21 bits per axis, so any
coordinate within +-300 km at 0.3 m voxels), ``torch.unique`` sorts the keys, and each voxel keeps
the mean probabilities, centroid and mean sensor range of its points. Looking up: every query
point's own voxel and its 26 neighbours are found with one ``searchsorted`` over a (9, N) key
array (the lowest cell of each column of 3 along z; the other two follow it in the sorted keys);
the nearest centroid within ``radius`` answers. No Python loop over points; it all runs on the
tensors' device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

_BITS = 21
_BIAS = 1 << (_BITS - 1)
_OFFSETS = torch.tensor([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
#: the key of a cell plus these is the key of the cell at each of ``_OFFSETS`` (the packing is linear
#: away from the +-300 km edge)
_KEY_STEPS = (_OFFSETS[:, 0] << (2 * _BITS)) + (_OFFSETS[:, 1] << _BITS) + _OFFSETS[:, 2]
_COLUMN_STEPS = _KEY_STEPS[::3]  # the lowest cell (z - 1) of each of the 9 columns around a cell


def voxel_keys(coords: torch.Tensor) -> torch.Tensor:
    """One int64 per (..., 3) integer voxel coordinate (each axis biased into 21 bits)."""
    c = (coords + _BIAS).clamp_(0, (1 << _BITS) - 1)
    return (c[..., 0] << (2 * _BITS)) | (c[..., 1] << _BITS) | c[..., 2]


@dataclass
class VoxelVotes:
    """The votes of one scan, one per occupied voxel, in the scan's own frame."""

    keys: torch.Tensor  # (V,) int64 sorted voxel keys
    centroid: torch.Tensor  # (V, 3) float32 mean position of the voxel's points
    probs: torch.Tensor  # (V, C) float32 mean class probabilities
    range: torch.Tensor  # (V,) float32 mean distance of the voxel's points to the sensor
    voxel: float  # edge length, metres

    @classmethod
    def build(cls, xyz: torch.Tensor, probs: torch.Tensor, voxel: float) -> VoxelVotes:
        """Votes of the points ``xyz`` (N, 3) with probabilities ``probs`` (N, C)."""
        xyz = xyz.float()
        keys, inverse = torch.unique(voxel_keys(torch.floor(xyz / voxel).long()), return_inverse=True)
        count = torch.bincount(inverse, minlength=keys.numel()).clamp_min(1).float().unsqueeze(1)
        summed = torch.zeros(keys.numel(), 4 + probs.shape[1], dtype=torch.float32, device=xyz.device)
        summed.index_add_(0, inverse, torch.cat([xyz, xyz.norm(dim=1, keepdim=True), probs.float()], 1))
        mean = summed / count
        return cls(keys, mean[:, :3].contiguous(), mean[:, 4:].contiguous(), mean[:, 3].contiguous(), voxel)

    @property
    def nbytes(self) -> int:
        """Bytes the votes hold (the window's memory per scan)."""
        return sum(t.numel() * t.element_size() for t in (self.keys, self.centroid, self.probs, self.range))

    def nearest(self, queries: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
        """For each query point (N, 3) in this scan's frame: (voxel index, -1 if none within
        ``radius``; its distance, inf if none). Searches the query's voxel and the 26 around it,
        so ``radius`` must not exceed ``voxel``."""
        n = queries.shape[0]
        if self.keys.numel() == 0 or n == 0:
            return torch.full((n,), -1, dtype=torch.long, device=queries.device), queries.new_full(
                (n,), float("inf")
            )
        q = queries.float()
        base = voxel_keys(torch.floor(q / self.voxel).long())
        # the 3 cells of a column along z have consecutive keys: one search per column finds the
        # first, and the 2 keys after it in the sorted keys are the other two if they exist
        low = base.unsqueeze(0) + _COLUMN_STEPS.to(queries.device).unsqueeze(1)  # (9, N)
        first = torch.searchsorted(self.keys, low)
        pos = (first.unsqueeze(1) + torch.arange(3, device=queries.device).view(1, 3, 1)).view(27, n)
        pos.clamp_(max=self.keys.numel() - 1)
        found = self.keys[pos] - low.repeat_interleave(3, dim=0)
        hit = (found >= 0) & (found <= 2)
        dist2 = torch.full(pos.shape, float("inf"), device=queries.device)
        cand, point = hit.nonzero(as_tuple=True)
        d2 = (self.centroid[pos[cand, point]] - q[point]).square().sum(dim=1)
        dist2[cand, point] = torch.where(d2 <= radius * radius, d2, torch.full_like(d2, float("inf")))
        best2, which = dist2.min(dim=0)
        best = best2.sqrt()
        index = pos.gather(0, which.unsqueeze(0)).squeeze(0)
        return torch.where(torch.isfinite(best), index, torch.full_like(index, -1)), best
