"""``harpnext evaluate`` on scan files whose ground truth is their own ``label`` field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harpnext import Segmenter
from harpnext.errors import InputError
from pipeline.cli import main
from pipeline.evaluate.scans import scan_file_pairs
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_PRESET

N = 400
DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("label", "u1")])


def _scan(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = np.zeros(N, DTYPE)
    for axis in "xyz":
        pts[axis] = rng.normal(scale=12.0, size=N)
    pts["intensity"] = rng.uniform(0, 1, N)
    return pts


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("w") / "nus.safetensors", MICRO_PRESET)


def test_a_structured_npy_label_field_is_the_ground_truth(tmp_path, weights, capsys):
    seg = Segmenter.from_weights(weights, device="cpu")
    scans = [_scan(seed) for seed in range(2)]
    for i, pts in enumerate(scans):
        np.save(tmp_path / f"{i:06d}.npy", pts)
    predicted = [seg.predict([p])[0].labels for p, _ in scan_file_pairs(tmp_path / "*.npy", seg.preset)]
    for i, (pts, labels) in enumerate(zip(scans, predicted, strict=True)):
        pts["label"] = labels  # the network's own answer, but the first scan's first 40 points wrong
        if i == 0:
            pts["label"][:40] = (labels[:40] + 1) % seg.preset.num_classes
        np.save(tmp_path / f"{i:06d}.npy", pts)
    assert main(["evaluate", str(tmp_path / "*.npy"), "-w", str(weights), "--json", "-q"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["oacc"] == pytest.approx(1 - 40 / (2 * N))


def test_label_ids_outside_the_label_set_are_refused(tmp_path, weights):
    seg = Segmenter.from_weights(weights, device="cpu")
    pts = _scan(0)
    pts["label"][:3] = 40  # a raw SemanticKITTI id (road), not a nuScenes class id
    pts["label"][3:6] = 255  # ignore
    np.save(tmp_path / "s.npy", pts)
    with pytest.raises(InputError, match=r"label holds \[40\], not class ids of nuscenes16"):
        list(scan_file_pairs(tmp_path / "s.npy", seg.preset))


def test_scans_without_any_ground_truth_are_refused(tmp_path, weights):
    seg = Segmenter.from_weights(weights, device="cpu")
    from numpy.lib.recfunctions import repack_fields

    np.save(tmp_path / "s.npy", repack_fields(_scan(0)[["x", "y", "z", "intensity"]]))
    with pytest.raises(InputError, match="no scan file has ground truth"):
        list(scan_file_pairs(tmp_path / "s.npy", seg.preset))
