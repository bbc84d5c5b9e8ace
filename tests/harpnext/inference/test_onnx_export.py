"""ONNX export: onnxruntime reproduces our fp32 logits at several point counts.

The point-count sweep uses a small range image (the graph is the same code at any image size) to
stay fast; the CLI test exports the real nuScenes network once and checks it the same way.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.inference.onnx_export import export_onnx
from harpnext.inference.weights_file import save_weights
from harpnext.presets import get_preset
from pipeline.cli import main

ort = pytest.importorskip("onnxruntime", reason="the onnx extra is not installed")
pytest.importorskip("onnx", reason="the onnx extra is not installed")

SMALL = dataclasses.replace(get_preset("nuscenes"), name="nuscenes-small", height=16, width=96)


def session(path):
    options = ort.SessionOptions()
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def agree(seg: Segmenter, sess, num_points: int) -> None:
    points = generate_scan(seg.preset, num_points=num_points, seed=num_points)
    ours = seg.logits(points)
    theirs = sess.run(["logits"], {"points": points})[0]
    assert theirs.shape == (num_points, seg.preset.num_classes)
    assert np.abs(theirs - ours).max() <= 1e-4 * np.abs(ours).max()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    torch.manual_seed(3)
    model = HARPNeXt(SMALL).eval()
    out = export_onnx(model, tmp_path_factory.mktemp("onnx") / "small.onnx")
    return Segmenter(SMALL, device="cpu", model=model), session(out)


@pytest.mark.parametrize("num_points", [1, 300, 2500, 9000])
def test_onnxruntime_matches_our_logits_at_any_point_count(small, num_points):
    agree(*small, num_points)


def test_cli_exports_the_weights_file(tmp_path, capsys):
    torch.manual_seed(4)
    model = HARPNeXt("nuscenes").eval()
    weights = tmp_path / "w.safetensors"
    save_weights(model, weights, model.preset)
    out = tmp_path / "model.onnx"
    assert main(["export", "onnx", str(weights), "-o", str(out)]) == 0
    agree(Segmenter("nuscenes", device="cpu", model=model), session(out), 700)
    before = out.read_bytes()
    assert main(["export", "onnx", str(weights), "-o", str(out)]) == 1
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(["export", "onnx", str(tmp_path / "none.safetensors"), "-o", str(tmp_path / "x.onnx")]) == 1
    assert not (tmp_path / "x.onnx").exists()
