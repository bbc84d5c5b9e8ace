"""Spherical (range-image) projection of points, in torch, on the points' own device.

The formula is the paper's Eq. 1 written as the official code evaluates it, in float32:
    yaw   = -atan2(y, x)                 pitch = asin(z / depth)
    col   = floor(0.5 * (yaw / pi + 1) * W)
    row   = floor((1 - (pitch + |fov_down|) / fov) * H)
both clamped into the image. Index arithmetic stays in float32/int64 whatever the network precision.
"""

from __future__ import annotations

import math

import torch


def point_depth(xyz: torch.Tensor) -> torch.Tensor:
    """Euclidean distance of each point to the sensor, (N,) float32."""
    return torch.linalg.norm(xyz.float(), ord=2, dim=1)


def spherical_projection(
    xyz: torch.Tensor,
    height: int,
    width: int,
    fov_up: float,
    fov_down: float,
    depth: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(row, col) int64 pixel of every point; angles in radians, fov_down negative.

    Points above or below the field of view are clamped to the first or last row. Callers must
    drop non-finite and zero-depth points first (their angle is undefined).
    """
    xyz = xyz.float()
    if depth is None:
        depth = point_depth(xyz)
    fov = abs(fov_up) + abs(fov_down)
    yaw = -torch.atan2(xyz[:, 1], xyz[:, 0])
    pitch = torch.arcsin(xyz[:, 2] / depth)
    u = 0.5 * (yaw / math.pi + 1.0) * width
    v = (1.0 - (pitch + abs(fov_down)) / fov) * height
    cols = torch.floor(u).clamp_(0, width - 1).long()
    rows = torch.floor(v).clamp_(0, height - 1).long()
    return rows, cols


def nearest_winner(pixel: torch.Tensor, depth: torch.Tensor, num_pixels: int) -> torch.Tensor:
    """For every pixel, the index of its nearest point (lowest index on equal depth), or -1 if empty.

    Two scatter-min passes make the winner well defined on CPU and CUDA alike, unlike
    sort-then-overwrite, whose last write is undefined on CUDA.
    """
    n = pixel.numel()
    inf = torch.full((num_pixels,), float("inf"), dtype=depth.dtype, device=depth.device)
    nearest = inf.scatter_reduce(0, pixel, depth, reduce="amin", include_self=True)
    is_nearest = depth == nearest[pixel]
    candidates = torch.where(is_nearest, torch.arange(n, device=pixel.device), n)
    winner = torch.full((num_pixels,), n, dtype=torch.long, device=pixel.device)
    winner = winner.scatter_reduce(0, pixel, candidates, reduce="amin", include_self=True)
    return torch.where(winner == n, torch.full_like(winner, -1), winner)
