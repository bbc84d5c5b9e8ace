"""ONNX export: onnxruntime reproduces our fp32 logits at several point counts and at edge values.

The point-count sweep uses a small range image (the graph is the same code at any image size) to
stay fast; the CLI test exports the real nuScenes network once and checks it the same way.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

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


def agree(seg: Segmenter, sess, num_points: int, points: np.ndarray | None = None) -> None:
    if points is None:
        points = generate_scan(seg.preset, num_points=num_points, seed=num_points)
    ours = seg.logits(points)
    theirs = sess.run(["logits"], {"points": points})[0]
    assert theirs.shape == (num_points, seg.preset.num_classes)
    assert np.abs(theirs - ours).max() <= 1e-4 * np.abs(ours).max()
    assert (theirs.argmax(1) == ours.argmax(1)).all()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    torch.manual_seed(3)
    model = HARPNeXt(SMALL).eval()
    out = export_onnx(model, tmp_path_factory.mktemp("onnx") / "small.onnx")
    return Segmenter(SMALL, device="cpu", model=model), session(out)


@pytest.mark.parametrize("num_points", [1, 300, 2500, 9000])
def test_onnxruntime_matches_our_logits_at_any_point_count(small, num_points):
    agree(*small, num_points)


@pytest.mark.parametrize(("axis", "zero"), [(0, -0.0), (0, 0.0), (1, -0.0), (1, 0.0)])
def test_exact_zero_coordinates_project_as_torch_atan2_does(small, axis, zero):
    """Scans stored at millimetre precision hold exact zeros; ONNX has no atan2, and a decomposition
    that reads the quadrant from ``x < 0`` / ``y > 0`` puts x = -0.0 or y = +0.0 half a turn away."""
    seg, sess = small
    points = generate_scan(seg.preset, num_points=3000, seed=11)
    nearest_axis = np.argsort(np.abs(points[:, axis]))[:300]
    points[nearest_axis, axis] = zero
    points[nearest_axis[:100], 1 - axis] *= -1  # both sides of the axis
    agree(seg, sess, len(points), points)


def test_points_on_pixel_borders(small):
    """Every point exactly on a column and a row border of the range image: onnxruntime's atan and
    asin may differ from torch's by an ulp, which puts such a point in the pixel on the other side
    (and changes its neighbours' pixel features). Labels still agree on >= 99 % (99.8 % measured);
    real scans almost never sit exactly on a border."""
    seg, sess = small
    p = seg.preset
    cols = np.arange(p.width) / p.width * 2 * np.pi - np.pi
    pitch = np.linspace(p.fov_down, p.fov_up, p.height + 1)
    yaw, elev = (a.ravel() for a in np.meshgrid(cols, pitch))
    r = 10.0
    xyz = np.stack([r * np.cos(elev) * np.cos(yaw), -r * np.cos(elev) * np.sin(yaw), r * np.sin(elev)], 1)
    points = np.concatenate([xyz, np.full((len(xyz), 1), 0.5)], 1).astype(np.float32)
    ours = seg.logits(points)
    theirs = sess.run(["logits"], {"points": points})[0]
    assert (theirs.argmax(1) == ours.argmax(1)).mean() >= 0.99


def test_the_graph_runs_without_shape_warnings(small, tmp_path):
    """No ``If`` around the per-pixel max (its branches differ in rank, and onnxruntime warned that
    the output shape did not match on every run)."""
    import onnx

    path = tmp_path / "small.onnx"
    export_onnx(small[0].model, path)
    assert not [n.name for n in onnx.load(str(path)).graph.node if n.op_type == "If"]
    code = (
        "import sys, onnxruntime as ort; from harpnext.bench.scangen import generate_scan;"
        "from harpnext.presets import get_preset;"
        "o = ort.SessionOptions(); o.log_severity_level = 2;"
        "s = ort.InferenceSession(sys.argv[1], o, providers=['CPUExecutionProvider']);"
        "s.run(['logits'], {'points': generate_scan(get_preset('nuscenes'), num_points=500, seed=0)})"
    )
    run = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert "onnxruntime" not in run.stderr, run.stderr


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
