"""The inference API: input order, ignore label for bad points, batch invariance, precisions."""

import numpy as np
import pytest
import torch

from harpnext import Segmenter, get_preset
from harpnext.bench.scangen import generate_scan
from harpnext.errors import InputError
from tests.helpers.segmenters import varied_segmenter
from tests.helpers.training import TINY_PRESET


@pytest.fixture(scope="module")
def seg():
    """The nuScenes network on a 16 x 96 range image: these tests are about the code around the
    network (order, batching, bad points), which is the same at every image size."""
    return varied_segmenter(scans=3, points=6000, preset=TINY_PRESET)


def scans():
    p = get_preset("nuscenes")
    return [
        generate_scan(p, 5000, seed=1),
        generate_scan(p, 3000, seed=2),
        generate_scan(p, 4000, seed=3),
    ]


def test_predict_types_and_order(seg):
    a = scans()[0]
    pred = seg.predict([a])[0]
    assert pred.labels.dtype == np.uint8 and pred.labels.shape == (5000,)
    assert pred.scores.dtype == np.float32 and pred.scores.shape == (5000,)
    assert (pred.labels < 16).all() and ((pred.scores > 0) & (pred.scores <= 1)).all()
    perm = np.random.default_rng(0).permutation(5000)
    shuffled = seg.predict([a[perm]])[0]
    np.testing.assert_array_equal(shuffled.labels, pred.labels[perm])
    np.testing.assert_allclose(shuffled.scores, pred.scores[perm], atol=1e-5)
    assert len(set(pred.labels.tolist())) > 1


def test_batch_invariance(seg):
    a, b, c = scans()
    alone = [seg.logits(s) for s in (a, b, c)]
    together = seg.predict([a, b, c])
    pairs = seg.predict([c, a])
    for logits, pred in zip(alone, together, strict=False):
        top = np.sort(logits, axis=1)
        clear = top[:, -1] - top[:, -2] > 1e-3  # ties may fall either way
        np.testing.assert_array_equal(pred.labels[clear], logits.argmax(1)[clear].astype(np.uint8))
    np.testing.assert_array_equal(pairs[1].labels, together[0].labels)
    np.testing.assert_allclose(pairs[1].scores, together[0].scores, atol=1e-4)


def test_bad_points_get_ignore_and_do_not_poison(seg):
    a = scans()[0]
    clean = seg.predict([a])[0]
    bad = a.copy()
    bad[[0, 10, 20, 30]] = [[np.nan, 0, 0, 1], [np.inf, 1, 1, 1], [0, 0, 0, 5], [1, -np.inf, 0, 1]]
    out = seg.predict([bad, a])
    assert list(out[0].labels[[0, 10, 20, 30]]) == [255] * 4
    assert list(out[0].scores[[0, 10, 20, 30]]) == [0.0] * 4
    np.testing.assert_array_equal(out[1].labels, clean.labels)
    assert np.isfinite(out[0].scores).all()


def test_points_whose_depth_underflows_or_overflows_are_left_out(seg):
    """Found by the fuzz test: (1e-30, 0, 0) has depth 0 in float32, so no angle and no pixel."""
    a = scans()[0]
    bad = a.copy()
    bad[[0, 1, 2]] = [[1e-30, 0, 0, 1], [0, -3e-25, 1e-30, 1], [3e38, 3e38, 0, 1]]
    out = seg.predict([bad, a])
    assert list(out[0].labels[[0, 1, 2]]) == [255] * 3
    assert np.isfinite(out[0].scores).all()


def test_empty_and_all_invalid_scans(seg):
    empty = np.zeros((0, 4), np.float32)
    nan = np.full((7, 4), np.nan, np.float32)
    out = seg.predict([empty, nan, scans()[1]])
    assert out[0].labels.shape == (0,)
    assert (out[1].labels == 255).all() and (out[1].scores == 0).all()
    assert out[2].labels.shape == (3000,)
    assert seg.predict([]) == []


def test_wrong_shape_is_input_error(seg):
    with pytest.raises(InputError, match="scan 1"):
        seg.predict([scans()[0], np.zeros((10, 3), np.float32)])


@pytest.fixture(scope="module")
def demo_fp32():
    """One 16k-point scan and the bundled weights' fp32 predictions on it (shared by both precisions:
    on a CPU without native bf16 every low-precision range image costs many fp32 ones)."""
    from harpnext.inference.weights_file import DEMO_WEIGHTS

    batch = [generate_scan(get_preset("nuscenes"), 16000, seed=1)]
    return batch, Segmenter.from_weights(DEMO_WEIGHTS, device="cpu").predict(batch)


@pytest.mark.parametrize(("precision", "floor"), [("bf16", 0.98), ("fp16", 0.995)])
def test_low_precision_agrees_with_fp32_on_trained_weights(precision, floor, demo_fp32):
    # A trained network (the bundled weights) has confident margins, so low precision flips few
    # labels: the README quotes ~98-99.9 % agreement. Measured here: bf16 99.7 %, fp16 99.96 %.
    from harpnext.inference.weights_file import DEMO_WEIGHTS

    batch, ref = demo_fp32
    low = Segmenter.from_weights(DEMO_WEIGHTS, device="cpu", precision=precision).predict(batch)
    for a, b in zip(low, ref, strict=True):
        assert a.labels.shape == b.labels.shape
        assert (a.labels == b.labels).mean() >= floor
        assert not np.array_equal(a.scores, b.scores)  # the low precision really ran


def test_unknown_precision():
    with pytest.raises(InputError):
        Segmenter("nuscenes", device="cpu", precision="int3")


def test_folded_inference_model_matches_batchnorm_model(seg):
    from harpnext.model.preprocess import preprocess

    a = scans()[0]
    folded = seg.inference_model
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in folded.modules())
    batch = preprocess(torch.from_numpy(a), [len(a)], seg.preset)
    with torch.inference_mode():
        ref = seg.model(batch)["logits"]
        out = folded(batch)["logits"]
    assert torch.allclose(out, ref, atol=1e-4 * float(ref.abs().max()))
    assert any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in seg.model.modules())


def test_refresh_picks_up_new_weights(seg):
    a = scans()[1]
    other = Segmenter("nuscenes", device="cpu", model=type(seg.model)(seg.preset))
    before = other.logits(a)
    with torch.no_grad():
        other.model.head.classifier.bias.add_(torch.arange(16, dtype=torch.float32))
    other.refresh()
    after = other.logits(a)
    np.testing.assert_allclose(
        after - before, np.broadcast_to(np.arange(16, dtype=np.float32), after.shape), atol=1e-3
    )
