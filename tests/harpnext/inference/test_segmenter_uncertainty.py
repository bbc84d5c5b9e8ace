"""``Segmenter.predict(..., uncertainty=True)``: per-point normalised softmax entropy."""

from __future__ import annotations

import numpy as np
import torch

from harpnext import Segmenter
from harpnext.inference.segmenter import Prediction


def test_without_uncertainty_there_is_no_entropy():
    seg = Segmenter(preset="nuscenes", device="cpu")
    assert seg.predict([]) == []
    assert Prediction(np.zeros(1, np.uint8), np.zeros(1, np.float32)).entropy is None


def test_entropy_is_the_normalised_softmax_entropy_of_the_logits():
    torch.manual_seed(0)
    seg = Segmenter(preset="nuscenes", device="cpu")
    rng = np.random.default_rng(0)
    r = rng.uniform(3.0, 30.0, 500)
    az = rng.uniform(-np.pi, np.pi, 500)
    el = np.deg2rad(rng.uniform(-25.0, 8.0, 500))
    xyz = [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    pts = np.stack([*xyz, rng.uniform(0, 255, 500)], 1).astype(np.float32)
    pts[::50, :3] = np.nan  # points left out
    (pred,) = seg.predict([pts], uncertainty=True)
    logits = torch.from_numpy(seg.logits(pts))
    p = torch.softmax(logits, dim=1)
    expect = (-(p * torch.log(p.clamp_min(1e-12))).sum(1) / np.log(p.shape[1])).numpy()
    valid = pred.labels != 255
    np.testing.assert_array_equal(pred.labels[valid], p.argmax(1).numpy()[valid])
    assert (~valid).sum() == 10 and (pred.entropy[~valid] == 1.0).all()
    np.testing.assert_allclose(pred.entropy[valid], expect[valid], atol=1e-4)
    assert ((pred.entropy >= 0) & (pred.entropy <= 1 + 1e-6)).all()
