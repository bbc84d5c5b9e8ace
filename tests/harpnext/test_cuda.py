"""CPU and CUDA agree: projection, nearest-point winner, labels, and fp32 logits within 1e-4.

Marked ``cuda``: skipped on machines without a GPU (like CI's); ``benchmarks/gpu/`` runs them on a
CUDA machine with ``python -m pytest -m cuda``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harpnext import Segmenter, get_preset
from harpnext.bench.scangen import generate_scan
from harpnext.model.preprocess import preprocess
from harpnext.model.projection import nearest_winner

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]

PRESETS = ["nuscenes", "semantickitti"]


@pytest.mark.parametrize("name", PRESETS)
def test_projection_and_nearest_winner_match(name):
    preset = get_preset(name)
    scan = torch.from_numpy(generate_scan(preset, 20_000, seed=4))
    cpu = preprocess(scan, [len(scan)], preset)
    gpu = preprocess(scan.cuda(), [len(scan)], preset)
    assert torch.equal(cpu.rows, gpu.rows.cpu()) and torch.equal(cpu.cols, gpu.cols.cpu())
    assert torch.equal(cpu.pixel, gpu.pixel.cpu())
    depth = scan[:, :3].norm(dim=1)
    pixels = preset.height * preset.width
    win_cpu = nearest_winner(cpu.pixel, depth, pixels)
    win_gpu = nearest_winner(gpu.pixel, depth.cuda(), pixels)
    assert torch.equal(win_cpu, win_gpu.cpu())


@pytest.mark.parametrize("name", PRESETS)
def test_labels_and_logits_match(name):
    torch.manual_seed(0)
    cpu = Segmenter(name, device="cpu")
    gpu = Segmenter(name, device="cuda", model=cpu.model)
    scans = [generate_scan(get_preset(name), n, seed=i) for i, n in enumerate((9_000, 15_000))]
    margins = []
    for scan in scans:
        a, b = cpu.logits(scan), gpu.logits(scan)
        scale = max(float(np.abs(a).max()), 1e-6)
        assert np.abs(a - b).max() / scale <= 1e-4
        top2 = np.sort(a, axis=1)[:, -2:]
        margins.append((top2[:, 1] - top2[:, 0]) / scale)
    for p, q, margin in zip(cpu.predict(scans), gpu.predict(scans), margins, strict=True):
        clear = margin > 1e-3  # a label may only differ where the two best logits all but tie
        assert np.array_equal(p.labels[clear], q.labels[clear])
        assert clear.mean() > 0.9
