"""Preset advice from vertical FOV and beams, on synthetic HDL-64E / HDL-32E scans and the real samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harpnext.presets import get_preset
from pipeline.info import inspect_log
from pipeline.info.preset_advice import (
    beams_from_scan_order,
    best_preset,
    cloud_beams,
    fit_warning,
    measure,
)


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


def test_a_ring_without_returns_still_counts():
    xyz = _rotating(HDL32, 1000, ring_major=False)
    ring = np.tile(np.arange(32), 1000)
    keep = ring != 7  # one laser blocked all round: no point of ring 7
    assert measure(xyz[keep], ring[keep])[:2] == (32, "ring field")
    assert measure(xyz[keep], ring[keep] + 1)[:2] == (32, "ring field")  # rings counted from 1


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


def _hdl64_kitti(seed: int = 0, columns: int = 2000, elev_noise_deg: float = 0.0) -> np.ndarray:
    """A real-looking HDL-64E scan stored laser by laser, as KITTI ``.bin`` files are: 64 lasers at the
    HDL-64E's uneven elevations, each laser's own rotational correction and horizontal offset (points
    near the -180/+180 deg cut behind the car jitter across it), range noise, upper lasers missing
    many returns (sky)."""
    rng = np.random.default_rng(seed)
    rings = []
    for k, el in enumerate(np.radians(HDL64_REAL)):
        az = np.pi - np.arange(columns) * (2 * np.pi / columns) + np.radians(rng.uniform(-4.0, 4.0))
        near = rng.random(columns) < 0.3
        r = np.where(near, rng.uniform(2.0, 6.0, columns), rng.uniform(6.0, 60.0, columns))
        r = r + rng.normal(0.0, 0.02, columns)
        e = el + np.radians(rng.normal(0.0, elev_noise_deg, columns))
        off = rng.uniform(-0.026, 0.026)
        x = r * np.cos(e) * np.cos(az) - off * np.sin(az)
        y = r * np.cos(e) * np.sin(az) + off * np.cos(az)
        keep = rng.random(columns) > (0.4 if k < 16 else 0.05)
        rings.append(np.stack([x, y, r * np.sin(e)], 1)[keep])
    return np.concatenate(rings).astype(np.float32)


#: HDL-64E elevations: upper block 32 lasers ~0.33 deg apart, lower block 32 lasers ~0.5 deg apart
HDL64_REAL = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])


def test_kitti_hdl64_scan_order_says_64() -> None:
    for seed in range(3):
        xyz = _hdl64_kitti(seed)
        assert beams_from_scan_order(xyz) == 64
        assert measure(xyz)[:2] == (64, "scan order")
    # azimuth-major and unordered points are not read as rings
    assert beams_from_scan_order(_rotating(HDL64_REAL, 2000, ring_major=False)) is None
    xyz = _hdl64_kitti(0)
    assert beams_from_scan_order(xyz[np.random.default_rng(0).permutation(len(xyz))]) is None


def _write_bins(folder: Path, scans: list[np.ndarray]) -> None:
    folder.mkdir(parents=True)
    for i, xyz in enumerate(scans):
        np.concatenate([xyz, np.full((len(xyz), 1), 0.5, np.float32)], 1).tofile(folder / f"{i:06d}.bin")


def test_info_and_label_count_the_same_beams(tmp_path: Path) -> None:
    from pipeline.pointcloud import codec_for
    from pipeline.sources import MessageRecord, open_source

    folder = tmp_path / "kitti" / "sequences" / "00" / "velodyne"
    _write_bins(folder, [_hdl64_kitti(0)])
    assert inspect_log(folder)["topics"][0]["cloud"]["beams"] == 64
    # unordered, noisy scans: the elevation histogram; info counts the first scan as label does
    rng = np.random.default_rng(0)
    scans = [_hdl64_kitti(s, 600, elev_noise_deg=0.04) for s in range(3)]
    scans = [x[rng.permutation(len(x))] for x in scans]
    folder = tmp_path / "noisy" / "sequences" / "00" / "velodyne"
    _write_bins(folder, scans)
    cloud = inspect_log(folder)["topics"][0]["cloud"]
    beams, how, _, _ = measure(scans[0].astype(np.float64))
    assert (cloud["beams"], cloud["beams_from"]) == (beams, how) == (beams, "elevation histogram")
    with open_source(folder) as src:
        first = next(r for r in src.records() if isinstance(r, MessageRecord))
        schema = first.channel.schema
        assert schema is not None
        codec = codec_for(schema.name, schema.encoding, schema.data, first.channel.message_encoding)
        assert codec is not None
        assert cloud_beams(codec.decode(first.data)) == (beams, how)  # what label's fit warning counts
