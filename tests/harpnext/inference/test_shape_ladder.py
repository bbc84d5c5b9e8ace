"""The shape ladder: padded batches give unpadded results, and memory stays flat over point counts.

The CPU's bf16/fp16 matmuls (oneDNN brgemm) keep per-shape kernel state for every new number of
points; without the ladder the memory test below grows by several MB per new point count.
"""

import gc
import os

import numpy as np
import pytest
import torch

from harpnext import Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.model.preprocess import ladder_size, preprocess
from tests.helpers.training import TINY_PRESET


@pytest.fixture(scope="module")
def model():
    """The tiny-preset network with non-trivial BatchNorm statistics (so points differ)."""
    torch.manual_seed(0)
    seg = Segmenter(TINY_PRESET, device="cpu")
    seg.model.train()
    with torch.no_grad():
        scan = torch.from_numpy(generate_scan(TINY_PRESET, 2000, seed=20))
        seg.model(preprocess(scan, [len(scan)], TINY_PRESET))
    return seg.model.eval()


def test_ladder_sizes():
    counts = (0, 1, 256, 257, 2047, 2048, 2049)
    assert [ladder_size(n) for n in counts] == [0, 256, 256, 512, 2048, 2048, 2304]
    assert ladder_size(26_000) == 26_624 and ladder_size(27_000) == 28_672
    many = np.arange(1, 300_000, 97)
    sizes = np.array([ladder_size(int(n)) for n in many])
    assert (sizes >= many).all() and (sizes <= many * 1.125 + 256).all()
    assert len({ladder_size(n) for n in range(24_000, 30_000)}) <= 4


def _scan(n: int, seed: int) -> np.ndarray:
    pts = generate_scan(TINY_PRESET, n, seed=seed)
    pts[3::37] = 0.0  # some points left out (zero depth): the valid count is not the input count
    pts[5::41, 0] = np.nan
    return pts


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_padding_changes_nothing(model, precision):
    on = Segmenter(TINY_PRESET, device="cpu", precision=precision, model=model)
    off = Segmenter(TINY_PRESET, device="cpu", precision=precision, model=model, shape_ladder=False)
    for i, n in enumerate([1, 300, 1001, 2600]):
        pts = _scan(n, seed=i)
        a, b = on.logits(pts), off.logits(pts)
        scale = max(float(np.abs(b).max()), 1e-6)
        assert float(np.abs(a - b).max()) <= 1e-6 * scale, (precision, n)
    sizes = [7, 300, 1001, 2049, 2600]
    batch = [_scan(n, seed=10 + i) for i, n in enumerate(sizes)]
    # the whole batch in one padded forward (as on CUDA) and scan by scan (the CPU default)
    whole = Segmenter(TINY_PRESET, device="cpu", precision=precision, model=model, scans_per_forward=8)
    for p, q, r in zip(on.predict(batch), off.predict(batch), whole.predict(batch), strict=True):
        for other in (q, r):
            np.testing.assert_array_equal(p.labels, other.labels)
            np.testing.assert_allclose(p.scores, other.scores, rtol=1e-6, atol=1e-7)


def _rss_mb() -> float:
    """Resident set size from /proc (Linux, where CI runs)."""
    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_memory_flat_over_point_counts(model, precision):
    """25 calls, each with a point count not seen before, after one warm-up call per ladder rung."""
    seg = Segmenter(TINY_PRESET, device="cpu", precision=precision, model=model)
    lo, hi = 1100, 2000
    rungs = sorted({ladder_size(n) for n in range(lo, hi + 1)})
    for n in rungs:  # warm-up: every shape the calls below can produce, once
        seg.predict([generate_scan(TINY_PRESET, n, seed=n)])
    seg.predict([generate_scan(TINY_PRESET, lo, seed=1)])
    before = _rss_mb()
    counts = np.random.default_rng(0).choice(np.arange(lo, hi), size=25, replace=False)
    for i, n in enumerate(counts):
        seg.predict([generate_scan(TINY_PRESET, int(n), seed=100 + i)])
    growth = _rss_mb() - before
    # without the ladder bf16 grows by about 8 MB per new point count here (about 200 MB in all)
    assert growth < 40, f"{precision}: RSS grew {growth:.0f} MB over 25 new point counts"
