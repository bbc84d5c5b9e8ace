"""A scan's class probabilities in a sorted voxel hash, looked up by the points of another scan.

Building: the points' voxel coordinates are packed into one int64 key (21 bits per axis, so any
coordinate within +-300 km at 0.3 m voxels), ``torch.unique`` sorts the keys, and each voxel keeps
the mean probabilities, centroid and mean sensor range of its points. Looking up: every query
point's own voxel and its 26 neighbours are found with one ``searchsorted`` over a (27, N) key
array; the nearest centroid within ``radius`` answers. No Python loop over points; it all runs on
the tensors' device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

_BITS = 21
_BIAS = 1 << (_BITS - 1)
_OFFSETS = torch.tensor([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])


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
        cell = torch.floor(queries.float() / self.voxel).long()
        want = voxel_keys(cell.unsqueeze(0) + _OFFSETS.to(queries.device).unsqueeze(1))  # (27, N)
        pos = torch.searchsorted(self.keys, want).clamp_(max=self.keys.numel() - 1)
        hit = self.keys[pos] == want
        dist = (self.centroid[pos] - queries.float().unsqueeze(0)).norm(dim=2)
        dist = torch.where(hit & (dist <= radius), dist, torch.full_like(dist, float("inf")))
        best, which = dist.min(dim=0)
        index = pos.gather(0, which.unsqueeze(0)).squeeze(0)
        return torch.where(torch.isfinite(best), index, torch.full_like(index, -1)), best
