"""A Segmenter whose random network gives varied predictions, for tests of what it returns."""

from __future__ import annotations

import torch

from harpnext import Preset, Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.model.preprocess import preprocess


def varied_segmenter(
    *, scans: int, points: int, seed: int = 0, preset: Preset | str = "nuscenes"
) -> Segmenter:
    """A fresh Segmenter on the CPU (default the full nuScenes network; a test of the code around the
    network passes ``tests.helpers.training.TINY_PRESET``) whose BatchNorm has seen ``scans``
    synthetic scans, so that predictions vary across points (fresh statistics give nearly one class
    everywhere)."""
    torch.manual_seed(seed)
    seg = Segmenter(preset, device="cpu")
    seg.model.train()
    with torch.no_grad():
        for i in range(scans):
            scan = torch.from_numpy(generate_scan(seg.preset, points, seed=10 + i))
            seg.model(preprocess(scan, [len(scan)], seg.preset))
    seg.model.eval()
    return seg
