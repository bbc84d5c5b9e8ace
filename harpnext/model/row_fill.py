"""Row fill: virtual points in the range-image rows a sparse sensor leaves empty between its beams.

The network's range image has the rows of the sensor it was trained for (the nuScenes preset: 32
rows over 40 degrees). A sensor with fewer beams (a VLP-16: 16 beams 2 degrees apart) fills only
every other row or so, and the 3x3 convolutions see stripes they never saw in training. Row fill
adds, for every empty pixel with an occupied pixel at most ``REACH`` rows above and below it in its
column, one virtual point between those two (x, y, z and intensity interpolated by row distance).
Virtual points only fill pixels; the caller drops their outputs (``original`` is False for them)
and never scores or writes them.

Measured with the demo weights on simulated VLP-16 drives (20 scans each, fp32): 44.4 -> 51.3 %
mIoU (``benchmarks/loop.py --seed 1``'s held-out drive) and 50.4 -> 57.1 % (``--seed 0``'s), about
2,700 virtual points per 20,000-point scan. On simulated HDL-32 drives, filling their few empty
pixels (0.23 % of their points) cost 0.2 points (``benchmarks/row_fill.py``). So ``auto`` fills
only the scans with *gap rows*: at least ``MIN_GAP_ROWS`` rows whose share of occupied pixels is
under ``GAP_RATIO`` of the less occupied of the best rows within ``REACH`` above and below them,
those being at least ``MIN_BEAM_SHARE`` occupied. Every scan of the simulated VLP-16 drives has 7
such rows on the nuScenes image (0 % between rows of 40-100 %); a real nuScenes HDL-32E scan has
none (its emptiest row is 29 % occupied).

Everything runs on the points' device in a few tensor operations per batch: no loop over points.
"""

from __future__ import annotations

import torch

from harpnext.errors import InputError
from harpnext.model.projection import nearest_winner, point_depth, spherical_projection
from harpnext.presets import Preset

ROW_FILL_MODES = ("auto", "on", "off")
REACH = 2  # rows up and down an empty pixel looks for an occupied one
GAP_RATIO = 0.25  # a gap row is occupied under this share of its neighbouring beams' rows
MIN_BEAM_SHARE = 0.2  # ... which are at least this share occupied
MIN_GAP_ROWS = 2  # auto fills a scan with at least this many gap rows


def check_row_fill(mode: str) -> str:
    """``mode`` if it is one of ``ROW_FILL_MODES``, else an ``InputError``."""
    if mode not in ROW_FILL_MODES:
        raise InputError(f"unknown row fill {mode!r}; choose {', '.join(ROW_FILL_MODES)}")
    return mode


def _nearest_occupied(grid: torch.Tensor, step: int) -> tuple[torch.Tensor, torch.Tensor]:
    """For every pixel of ``grid`` (B, H, W point indices, -1 empty), the nearest occupied pixel's
    point within ``REACH`` rows upwards (``step`` -1) or downwards (+1), and its row distance."""
    found = torch.full_like(grid, -1)
    distance = torch.zeros_like(grid)
    for k in range(REACH, 0, -1):  # nearer rows overwrite farther ones
        shifted = torch.full_like(grid, -1)
        if step < 0:
            shifted[:, k:] = grid[:, :-k]
        else:
            shifted[:, :-k] = grid[:, k:]
        hit = shifted >= 0
        found = torch.where(hit, shifted, found)
        distance = torch.where(hit, torch.full_like(grid, k), distance)
    return found, distance


def pixel_grid(points: torch.Tensor, sizes: torch.Tensor, preset: Preset) -> torch.Tensor:
    """(B, H, W) int64: the index of each pixel's nearest point in the concatenated batch, -1 empty.

    ``points`` (N, F) finite with non-zero depth, ``sizes`` (B,) per-scan counts."""
    b, h, w = int(sizes.numel()), preset.height, preset.width
    scan = torch.repeat_interleave(torch.arange(b, device=points.device), sizes.to(points.device))
    xyz = points[:, :3].float()
    depth = point_depth(xyz)
    rows, cols = spherical_projection(xyz, h, w, preset.fov_up, preset.fov_down, depth)
    return nearest_winner((scan * h + rows) * w + cols, depth, b * h * w).view(b, h, w)


def gap_rows(grid: torch.Tensor) -> torch.Tensor:
    """(B,) int64: each scan's gap rows in its ``pixel_grid``, the rows its beams skip (see the
    module docstring)."""
    share = (grid >= 0).float().mean(dim=2)
    above = torch.zeros_like(share)
    below = torch.zeros_like(share)
    for k in range(1, REACH + 1):
        above[:, k:] = torch.maximum(above[:, k:], share[:, :-k])
        below[:, :-k] = torch.maximum(below[:, :-k], share[:, k:])
    beams = torch.minimum(above, below)
    gap = (beams >= MIN_BEAM_SHARE) & (share < GAP_RATIO * beams)
    return gap.sum(dim=1)


def virtual_points(points: torch.Tensor, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The virtual points of the batch whose ``pixel_grid`` is ``grid``, and the scan of each:
    ((V, F) points, (V,) int64 scan ids)."""
    up, up_rows = _nearest_occupied(grid, -1)
    down, down_rows = _nearest_occupied(grid, +1)
    empty = (grid < 0) & (up >= 0) & (down >= 0)
    a, z = up[empty], down[empty]
    toward_up = (down_rows[empty] / (up_rows[empty] + down_rows[empty])).to(points.dtype).unsqueeze(1)
    scan = torch.arange(grid.shape[0], device=grid.device).view(-1, 1, 1).expand_as(grid)[empty]
    return toward_up * points[a] + (1 - toward_up) * points[z], scan


def fill_rows(
    points: torch.Tensor, sizes: torch.Tensor, preset: Preset, mode: str = "auto"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each scan's points followed by its virtual points (``mode``: auto, on or off).

    Returns (points, sizes, original): the new concatenated batch, its per-scan counts and a bool
    mask that is True for the input's points, which keep their order. ``off``, or no scan to fill,
    returns the input as it is."""
    check_row_fill(mode)
    sizes = sizes.to(points.device)
    keep_all = torch.ones(points.shape[0], dtype=torch.bool, device=points.device)
    if mode == "off" or points.shape[0] == 0:
        return points, sizes, keep_all
    grid = pixel_grid(points, sizes, preset)
    filled = gap_rows(grid) >= MIN_GAP_ROWS if mode == "auto" else None
    if filled is not None and not bool(filled.any()):  # one check a batch: a dense sensor's path
        return points, sizes, keep_all
    made, scan = virtual_points(points, grid)
    if filled is not None:
        made, scan = made[filled[scan]], scan[filled[scan]]
    counts = torch.bincount(scan, minlength=sizes.numel())
    real_scan = torch.repeat_interleave(torch.arange(sizes.numel(), device=points.device), sizes)
    order = torch.argsort(torch.cat([2 * real_scan, 2 * scan + 1]), stable=True)
    original = torch.cat([keep_all, torch.zeros(made.shape[0], dtype=torch.bool, device=points.device)])
    return torch.cat([points, made])[order], sizes + counts, original[order]
