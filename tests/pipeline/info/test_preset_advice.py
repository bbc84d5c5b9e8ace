"""Preset advice from vertical FOV and beams, on synthetic HDL-64E / HDL-32E scans and the real samples."""

from __future__ import annotations

import numpy as np

from harpnext.presets import get_preset
from pipeline.info import inspect_log
from pipeline.info.preset_advice import beams_from_scan_order, best_preset, fit_warning, measure


def _rotating(elev_deg: np.ndarray, columns: int, ring_major: bool, seed: int = 0) -> np.ndarray:
    """A rotating LiDAR's points (range 5..40 m), stored ring by ring or firing by firing."""
    rng = np.random.default_rng(seed)
    el = np.radians(elev_deg)[:, None]
    az = np.linspace(np.pi, -np.pi, columns, endpoint=False)[None, :]
    r = rng.uniform(5, 40, (el.shape[0], columns))
    xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], -1)
    if not ring_major:
        xyz = xyz.transpose(1, 0, 2)
    return xyz.reshape(-1, 3).astype(np.float32)


HDL64 = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)])
HDL32 = np.linspace(10.0, -30.0, 32)


def test_hdl64_gets_semantickitti_stored_or_shuffled():
    xyz = _rotating(HDL64, 1000, ring_major=True)
    assert beams_from_scan_order(xyz) == 64
    beams, how, up, down = measure(xyz)
    assert (beams, how) == (64, "scan order") and best_preset(beams, up, down) == "semantickitti"
    shuffled = xyz[np.random.default_rng(1).permutation(len(xyz))]
    beams, how, up, down = measure(shuffled)
    assert how == "elevation histogram" and best_preset(beams, up, down) == "semantickitti"
    assert fit_warning(get_preset("semantickitti"), 64, up, down) is None
    warning = fit_warning(get_preset("nuscenes"), 64, up, down)
    assert warning and "semantickitti fits better" in warning


def test_hdl32_firing_order_gets_nuscenes():
    xyz = _rotating(HDL32, 1000, ring_major=False)
    assert beams_from_scan_order(xyz) is None  # azimuth-major: no per-ring wrap-arounds
    ring = np.tile(np.arange(32), 1000)
    beams, how, up, down = measure(xyz, ring)
    assert (beams, how) == (32, "ring field") and best_preset(beams, up, down) == "nuscenes"
    assert fit_warning(get_preset("nuscenes"), beams, up, down) is None


def test_real_samples(shared, tmp_path):
    sweep = next((shared / "samples" / "nuscenes").rglob("*.pcd.bin"))
    cloud = inspect_log(sweep)["topics"][0]["cloud"]
    assert cloud["best_preset"] == "nuscenes" and cloud["beams"] == 32
    # the real 50-point SemanticKITTI sample is too small for a FOV; a 64-beam KITTI-layout file is not
    xyz = _rotating(HDL64, 600, ring_major=True)
    path = tmp_path / "sequences" / "00" / "velodyne" / "004139.bin"
    path.parent.mkdir(parents=True)
    np.concatenate([xyz, np.zeros((len(xyz), 1), np.float32)], 1).tofile(path)
    cloud = inspect_log(path)["topics"][0]["cloud"]
    assert cloud["best_preset"] == "semantickitti" and cloud["beams"] == 64


def test_label_warns_once_per_topic(tmp_path):
    from pipeline.label import TopicPlan
    from pipeline.sources import open_source

    xyz = _rotating(HDL64, 600, ring_major=True)
    folder = tmp_path / "sequences" / "00" / "velodyne"
    folder.mkdir(parents=True)
    for i in range(3):
        np.concatenate([xyz, np.full((len(xyz), 1), 0.5, np.float32)], 1).tofile(folder / f"{i:06d}.bin")
    notes: list[str] = []
    plan = TopicPlan((), 255.0, None, "/labelled", notes.append, preset=get_preset("nuscenes"))
    with open_source(folder) as src:
        items = [plan.prepare(rec) for rec in src.records()]
    assert all(it.points is not None for it in items)
    warnings = [n for n in notes if "does not fit preset nuscenes" in n]
    assert len(warnings) == 1 and "semantickitti fits better" in warnings[0]
    notes.clear()
    plan = TopicPlan((), 1.0, None, "/labelled", notes.append, preset=get_preset("semantickitti"))
    with open_source(folder) as src:
        [plan.prepare(rec) for rec in src.records()]
    assert not [n for n in notes if "does not fit" in n]
