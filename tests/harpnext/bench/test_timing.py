"""`harpnext bench`: the JSON figures exist, are consistent, and come from real measurements."""

import json

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from harpnext import HARPNeXt, get_preset
from harpnext.bench.classical import classical_preprocess
from harpnext.bench.scangen import generate_scan
from harpnext.model.preprocess import preprocess
from pipeline.cli import main


def test_bench_json_keys_and_consistency(capsys, tmp_path):
    # one timed bf16 scan and no warm-up: bf16 is emulated (many times fp32) on CPUs without it, and
    # every figure checked here is a property of one measurement
    scan = generate_scan(get_preset("nuscenes"), 4000, seed=0)
    path = tmp_path / "scan.npy"
    np.save(path, scan)
    assert (
        main(
            [
                "bench",
                "--preset",
                "nuscenes",
                "--scans",
                "1",
                "--warmup",
                "0",
                "--input",
                str(path),
                "--precision",
                "bf16",
                "--json",
            ]
        )
        == 0
    )
    [r] = json.loads(capsys.readouterr().out)
    for key in (
        "preset",
        "device",
        "params",
        "macs",
        "preprocess_ms",
        "inference_ms",
        "total_ms",
        "peak_memory_mb",
        "classical_preprocess_ms",
        "preprocess_speedup",
    ):
        assert key in r, key
    assert r["preset"] == "nuscenes" and r["device"] == "cpu" and r["params"] == 5_381_392
    assert r["points_per_scan"] == 4000
    # MACs: the bench's figure equals an independent count of one forward pass of the plain
    # (unfolded) network on the same scan: folding BatchNorm adds no multiply-accumulates. With
    # autograd on, every layer runs as plain aten ops (no fused oneDNN linear), which the counter
    # knows without help.
    model = HARPNeXt(get_preset("nuscenes")).eval()
    batch = preprocess(torch.from_numpy(scan), [len(scan)], get_preset("nuscenes"))
    with FlopCounterMode(display=False) as counter, torch.enable_grad():
        model(batch, with_aux=False)
    assert r["macs"] == counter.get_total_flops() // 2
    # the speed-up of our pre-processing is the ratio of the two medians it reports
    ratio = r["classical_preprocess_ms"]["median"] / r["preprocess_ms"]["median"]
    assert r["preprocess_speedup"] == pytest.approx(ratio, rel=0.02, abs=0.01)
    assert r["total_ms"]["median"] == pytest.approx(
        r["preprocess_ms"]["median"] + r["inference_ms"]["median"], rel=0.5
    )
    for key in ("preprocess_ms", "inference_ms", "total_ms"):
        assert 0 < r[key]["median"] <= r[key]["p90"]
    assert r["matmul_gflops"] > 0 and r["achieved_fraction"] > 0
    assert 0 <= r["label_agreement_vs_fp32"] <= 1 and r["speedup_vs_fp32"] > 0


def test_bench_rejects_bad_input(tmp_path, capsys):
    assert main(["bench", "--preset", "nuscenes", "--input", str(tmp_path / "missing.bin")]) == 1
    assert main(["bench", "--preset", "nope", "--scans", "1"]) == 1
    assert "unknown preset" in capsys.readouterr().err


def test_classical_and_device_preprocessing_agree():
    preset = get_preset("nuscenes")
    scan = generate_scan(preset, 5000, seed=2)
    ours = preprocess(__import__("torch").from_numpy(scan), [5000], preset)
    ref = classical_preprocess(scan, preset)
    np.testing.assert_array_equal(ours.rows.numpy(), ref["rows"])
    np.testing.assert_array_equal(ours.cols.numpy(), ref["cols"])
    np.testing.assert_allclose(ours.features.numpy(), ref["features"], atol=1e-4)


def test_load_scans_drops_what_the_segmenter_leaves_out_and_refuses_unusable_files(tmp_path):
    from harpnext.bench.timing import load_scans
    from harpnext.errors import InputError

    kitti, nus = get_preset("semantickitti"), get_preset("nuscenes")
    rows = [[1, 2, 3, 0.5], [np.nan, 0, 0, 1], [0, 0, 0, 1], [3e38, 3e38, 0, 1], [4, 0, 0, 2]]
    pts = np.array(rows, np.float32)
    np.save(tmp_path / "a.npy", pts)
    (got,) = load_scans(tmp_path / "a.npy", kitti)
    np.testing.assert_array_equal(got, pts[[0, 4]])  # NaN, zero depth and overflowing depth dropped
    np.savez(tmp_path / "b.npz", points=np.hstack([pts, np.ones((5, 1), np.float32)]))
    np.testing.assert_array_equal(load_scans(tmp_path / "b.npz", kitti)[0], pts[[0, 4]])
    np.hstack([pts, np.zeros((5, 1), np.float32)]).tofile(tmp_path / "c.bin")  # 25 floats: 5 per point
    np.testing.assert_array_equal(load_scans(tmp_path / "c.bin", nus)[0], pts[[0, 4]])
    np.savez(tmp_path / "none.npz", other=pts)
    np.save(tmp_path / "flat.npy", np.zeros(8, np.float32))
    np.save(tmp_path / "nan.npy", np.full((3, 4), np.nan, np.float32))
    np.zeros(7, np.float32).tofile(tmp_path / "seven.bin")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    for name, message in (
        ("none.npz", "an .npz without a 'points' array"),
        ("flat.npy", r"points must be an \(N, >=4\) numeric array, not \(8,\) float32"),
        ("nan.npy", "no finite point with non-zero depth"),
        ("seven.bin", "28 bytes is not a whole number of 4-float32 points"),
        ("junk.npy", "not a readable scan file"),
    ):
        with pytest.raises(InputError, match=message):
            load_scans(tmp_path / name, kitti)
