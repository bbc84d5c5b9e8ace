"""Test-time augmentation: views batched through the network, probabilities fused back."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from harpnext import get_preset
from harpnext.bench.scangen import generate_scan
from harpnext.errors import InputError
from harpnext.inference.tta import (
    MAX_VIEWS,
    AugmentedSegmenter,
    View,
    default_views,
    view_points,
    views_per_forward,
)
from tests.helpers.segmenters import varied_segmenter


@pytest.fixture(scope="module")
def seg():
    return varied_segmenter(scans=2, points=4000)


@pytest.fixture(scope="module")
def scan():
    pts = generate_scan(get_preset("nuscenes"), 3000, seed=1)
    pts[5] = np.nan  # a point left out keeps 255
    return pts


def test_identity_only_equals_plain_predict(seg, scan):
    plain = seg.predict([scan], uncertainty=True)[0]
    tta = AugmentedSegmenter(seg, 1).predict([scan], uncertainty=True)[0]
    np.testing.assert_array_equal(tta.labels, plain.labels)
    np.testing.assert_allclose(tta.scores, plain.scores, atol=1e-6)
    assert tta.entropy is not None and plain.entropy is not None
    np.testing.assert_allclose(tta.entropy, plain.entropy, atol=1e-5)
    assert tta.labels[5] == 255 and tta.scores[5] == 0


def _count_forwards(seg, monkeypatch) -> list[list[int]]:
    """The point counts of each network call ``seg`` makes from now on, one list per call."""
    calls: list[list[int]] = []
    forward = seg._forward_valid

    def counted(points, sizes):
        calls.append(sizes.tolist())
        return forward(points, sizes)

    monkeypatch.setattr(seg, "_forward_valid", counted)
    return calls


def test_views_change_the_result_in_one_network_call(seg, scan, monkeypatch):
    forward = seg._forward_valid
    calls = _count_forwards(seg, monkeypatch)
    aug = AugmentedSegmenter(seg, 4, chunk=4)
    probs, valid = aug.probabilities(scan)
    assert calls == [[len(scan)] * 4]  # the 4 views as one batch of 4 scans, one forward
    assert probs.shape == (len(scan), 16) and not bool(valid[5]) and int(valid.sum()) == len(scan) - 1
    torch.testing.assert_close(probs[valid].sum(dim=1), torch.ones(len(scan) - 1), atol=1e-4, rtol=0)
    monkeypatch.setattr(seg, "_forward_valid", forward)
    plain = seg.predict([scan])[0]
    fused = aug.predict([scan])[0]
    # the fused probabilities differ from the identity view's: scores everywhere, labels somewhere
    assert np.abs(fused.scores - plain.scores)[valid.numpy()].mean() > 1e-3
    assert (fused.labels != plain.labels).any()


def test_views_are_the_transforms_they_name():
    pts = torch.tensor([[10.0, 2.0, -1.0, 7.0]])
    mirror, mirror_off_grid, mirror_x_off_grid = default_views(4, 480)[1:4]
    assert mirror_off_grid.yaw_columns == 0.5 and mirror_x_off_grid.yaw_columns == 0.5
    half = View(mirror_x=True, mirror_y=True)  # a half turn
    out = view_points(pts, (View(), mirror, half, View(mirror_x=True), View(scale=0.95)), 480)
    torch.testing.assert_close(out[0], pts[0])
    torch.testing.assert_close(out[1], torch.tensor([10.0, -2.0, -1.0, 7.0]))
    torch.testing.assert_close(out[2], torch.tensor([-10.0, -2.0, -1.0, 7.0]))
    torch.testing.assert_close(out[3], torch.tensor([-10.0, 2.0, -1.0, 7.0]))
    torch.testing.assert_close(out[4], torch.tensor([9.5, 1.9, -0.95, 7.0]))
    # half a column of a 480-column image turns by pi / 480 after the mirror
    a = np.pi / 480
    turned = view_points(pts, (mirror_off_grid,), 480)[0]
    want = torch.tensor([10 * np.cos(a) + 2 * np.sin(a), 10 * np.sin(a) - 2 * np.cos(a), -1.0, 7.0])
    torch.testing.assert_close(turned, want.float(), atol=1e-5, rtol=0)


def test_views_fuse_as_a_normalised_geometric_mean(seg, scan):
    views = default_views(2, 480)
    fused, valid = AugmentedSegmenter(seg, views, chunk=2).probabilities(scan)
    each = [AugmentedSegmenter(seg, (v,)).probabilities(scan)[0] for v in views]
    logp = [torch.log(p[valid].clamp_min(1e-38)) for p in each]
    want = torch.softmax((logp[0] + logp[1]) / 2, dim=1)
    torch.testing.assert_close(fused[valid], want, atol=1e-5, rtol=0)
    arithmetic = (each[0][valid] + each[1][valid]) / 2
    assert (fused[valid] - arithmetic).abs().max() > 1e-3  # not the plain mean of probabilities
    assert torch.equal(fused[~valid], torch.zeros_like(fused[~valid]))


@pytest.mark.parametrize("n", [0, MAX_VIEWS + 1])
def test_view_count_out_of_range(seg, n):
    with pytest.raises(InputError, match="--tta takes 1 to"):
        AugmentedSegmenter(seg, n)


def test_views_in_chunks_give_the_same_mean_with_one_call_per_chunk(seg, scan, monkeypatch):
    whole = AugmentedSegmenter(seg, 3, chunk=3).probabilities(scan)
    calls = _count_forwards(seg, monkeypatch)
    chunked = AugmentedSegmenter(seg, 3, chunk=2).probabilities(scan)
    n = len(scan)
    assert calls == [[n, n], [n]]  # batched per chunk: the peak holds two views' pixel maps, not three
    torch.testing.assert_close(chunked[0], whole[0], atol=1e-5, rtol=0)
    assert torch.equal(chunked[1], whole[1])
    assert AugmentedSegmenter(seg, 3).chunk == 1  # the CPU's default: as the plain job, one scan a call


def test_views_per_forward_follows_the_plain_batch(seg):
    assert views_per_forward(seg, 8) == 1  # the CPU runs one scan per forward in a plain batch too
    cuda = SimpleNamespace(scans_per_forward=None, device=torch.device("cuda"))
    assert views_per_forward(cuda, 8) == 8
    assert views_per_forward(SimpleNamespace(scans_per_forward=3, device=torch.device("cpu")), 8) == 3
    with pytest.raises(InputError, match="at least 1"):
        AugmentedSegmenter(seg, 2, chunk=0)
