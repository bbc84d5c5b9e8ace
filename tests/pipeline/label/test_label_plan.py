"""Topic selection, the intensity rule, the progress bar and ``harpnext info`` (no network needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.errors import LogError
from pipeline.info import best_preset, estimate_beams, inspect_log
from pipeline.label import TopicPlan
from pipeline.label.progress import _Progress
from pipeline.sources import MessageRecord, open_source
from tests.helpers.logs import (
    Layout,
    make_cloud,
    write_foxglove_json_mcap,
    write_ros1_bag,
    write_ros2_mcap,
)


def _records(path):
    with open_source(path) as src:
        return [r for r in src.records() if isinstance(r, MessageRecord)]


def _plan(topics=(), scale=None, intensity_max=255.0):
    notes = []
    return TopicPlan(tuple(topics), intensity_max, scale, "/labelled", notes.append), notes


U8 = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("intensity", "u1", 12, 1)], 16)
BIG = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("i", "f4", 12, 1)], 16)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("plan") / "drive.mcap"
    big = make_cloud(BIG, 40, seed=3)
    big_data = np.frombuffer(big.data, np.uint8).copy()
    grid = big_data.view(np.dtype({"names": ["i"], "formats": ["<f4"], "offsets": [12], "itemsize": 16}))
    grid["i"] = np.linspace(0, 200, 40, dtype=np.float32)
    big.data = big_data.tobytes()
    write_ros2_mcap(
        path,
        {
            "/unit": [make_cloud("plain", 40, seed=1), make_cloud("plain", 40, seed=2)],
            "/u8": [make_cloud(U8, 40, seed=2)],
            "/big": [big],
            "/none": [make_cloud("noint", 40, seed=4), make_cloud("noint", 40, seed=5)],
        },
        chatter=1,
    )
    return path


def test_intensity_rule_per_topic(log):
    plan, notes = _plan()
    items = [plan.prepare(r) for r in _records(log)]
    by_topic = {}
    for it in items:
        if it.points is not None:
            by_topic.setdefault(it.record.channel.topic, []).append(it)
    assert set(by_topic) == {"/unit", "/u8", "/big", "/none"}  # /chatter is no cloud
    unit = by_topic["/unit"][0]
    np.testing.assert_allclose(unit.points[:, 3], unit.cloud.column("intensity") * 255, rtol=1e-6)
    np.testing.assert_array_equal(
        by_topic["/u8"][0].points[:, 3], by_topic["/u8"][0].cloud.column("intensity")
    )
    np.testing.assert_array_equal(by_topic["/big"][0].points[:, 3], np.linspace(0, 200, 40, dtype=np.float32))
    assert not by_topic["/none"][0].points[:, 3].any() and not by_topic["/none"][1].points[:, 3].any()
    warnings = [n for n in notes if "no intensity" in n]
    assert len(warnings) == 1 and "/none" in warnings[0]  # once per topic, not per scan
    assert [it.frame_index for it in by_topic["/unit"]] == [0, 1]
    assert plan.rules["/unit"] == "intensity 0..1 x 255 -> 0..255"


def test_semantickitti_scale_and_explicit_override(log):
    plan, _ = _plan(intensity_max=1.0)
    items = [plan.prepare(r) for r in _records(log)]
    u8 = next(it for it in items if it.points is not None and it.record.channel.topic == "/u8")
    np.testing.assert_allclose(u8.points[:, 3], u8.cloud.column("intensity") / 255.0, rtol=1e-6)
    plan, _ = _plan(topics=("/unit",), scale=2.0)
    items = [plan.prepare(r) for r in _records(log)]
    picked = [it for it in items if it.points is not None]
    assert {it.record.channel.topic for it in picked} == {"/unit"}
    np.testing.assert_allclose(picked[0].points[:, 3], picked[0].cloud.column("intensity") * 2.0, rtol=1e-6)


def test_naming_a_non_cloud_topic_is_an_error(log):
    plan, _ = _plan(topics=("/chatter",))
    with pytest.raises(LogError, match="not a supported point cloud"):
        for r in _records(log):
            plan.prepare(r)


def test_progress_bar_shows_rate_and_eta(capsys):
    bar = _Progress(True)
    bar.update(0.5, 10, 2.0)
    bar.print("a note")
    bar.close()
    bar.close()
    err = capsys.readouterr().err
    assert "scans/s" in err and "ETA" in err and "a note" in err and "5.0 scans/s" in err
    quiet = _Progress(False)
    quiet.update(0.5, 1, 1.0)
    quiet.close()
    assert capsys.readouterr().err == ""


def test_info_text_and_json(log, capsys):
    assert main(["info", str(log)]) == 0
    text = capsys.readouterr().out
    assert "container:  mcap (profile ros2" in text and "/unit" in text and "[LiDAR]" in text
    assert "points per scan: min 40, median 40, max 40" in text and "best preset:" in text
    assert main(["info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/unit"]["count"] == 2 and topics["/chatter"]["lidar"] is False
    assert (
        topics["/chatter"]["type"] == "std_msgs/msg/String" and topics["/unit"]["message_encoding"] == "cdr"
    )
    cloud = topics["/unit"]["cloud"]
    assert [f["name"] for f in cloud["fields"]] == ["x", "y", "z", "intensity"] and cloud[
        "organised"
    ] is False
    assert info["metadata"] == ["recording"] and info["attachments"] == ["calib.yaml"]
    assert info["duration_s"] == pytest.approx((info["end_ns"] - info["start_ns"]) / 1e9)


def test_info_on_a_ros1_bag_and_foxglove_json(tmp_path):
    bag = tmp_path / "d.bag"
    write_ros1_bag(bag, {"/org": [make_cloud("organised", 64, seed=1)]})
    info = inspect_log(bag)
    assert (info["container"], info["profile"]) == ("ros1-bag", "ros1")
    org = next(t for t in info["topics"] if t["topic"] == "/org")["cloud"]
    assert org["organised"] and org["beams"] == 4 and org["beams_from"] == "organised height"
    fox = tmp_path / "f.mcap"
    write_foxglove_json_mcap(fox, {"/fox": [make_cloud("padded", 300, seed=2)]}, type_names=True)
    t = inspect_log(fox)["topics"][0]
    assert t["type"] == "foxglove.PointCloud" and t["cloud"]["beams"] == 32  # from the ring field


def test_beam_estimate_and_preset_choice():
    rng = np.random.default_rng(0)
    rings = np.linspace(-30, 10, 32)  # an HDL-32E-like fan
    elev = np.repeat(rings, 500) + rng.normal(0, 0.01, 32 * 500)
    assert estimate_beams(elev) == 32
    assert best_preset(32, 10.0, -30.0) == "nuscenes"
    assert best_preset(64, 3.0, -25.0) == "semantickitti"
    assert main(["info", "/definitely/not/here.mcap"]) == 1


def test_info_on_a_truncated_log(tmp_path, capsys):
    full, cut = tmp_path / "full.mcap", tmp_path / "cut.mcap"
    write_ros2_mcap(
        full, {"/p": [make_cloud("plain", 40, seed=i) for i in range(4)]}, chatter=4, chunk_size=256
    )
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    assert main(["info", str(cut)]) == 1
    assert "--salvage" in capsys.readouterr().err
    info = inspect_log(cut, salvage=True)
    assert info["damaged_at"].startswith("byte") and 0 < info["messages"] < 8


def test_info_on_the_real_nuscenes_sweep(tmp_path):
    from tests.helpers.logs import SampleCloud
    from tests.helpers.shared import NUSCENES_SWEEP, shared_path

    sweep = shared_path(NUSCENES_SWEEP)
    pts = np.fromfile(sweep, dtype=np.float32).reshape(-1, 5)
    ring = pts[:, 4].astype(np.uint16)
    rec = np.zeros(
        len(pts),
        np.dtype(
            {
                "names": ["x", "y", "z", "intensity", "ring"],
                "formats": ["<f4"] * 4 + ["<u2"],
                "offsets": [0, 4, 8, 12, 16],
                "itemsize": 20,
            }
        ),
    )
    for i, n in enumerate(("x", "y", "z", "intensity")):
        rec[n] = pts[:, i]
    rec["ring"] = ring
    lay = Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("z", "f4", 8, 1),
            ("intensity", "f4", 12, 1),
            ("ring", "u2", 16, 1),
        ],
        20,
    )
    c = SampleCloud(
        lay,
        rec.tobytes(),
        len(pts),
        pts[:, :3].astype(np.float64),
        pts[:, 3].astype(np.float64),
        1_532_402_927_647_951_000,
        "LIDAR_TOP",
    )
    path = tmp_path / "nuscenes.mcap"
    write_ros2_mcap(path, {"/LIDAR_TOP": [c]}, chatter=0)
    cloud = inspect_log(path)["topics"][0]["cloud"]
    assert cloud["beams"] == 32 and cloud["beams_from"] == "ring field"  # an HDL-32E
    assert cloud["vertical_fov_deg"]["up"] == pytest.approx(10.7, abs=0.5)
    assert cloud["vertical_fov_deg"]["down"] == pytest.approx(-30.7, abs=0.5)
    assert cloud["best_preset"] == "nuscenes"


# ------------------------------------------------------------ intensity that fits the older rule badly
def _with_field(layout: Layout, name: str, values: np.ndarray, seed: int):
    """A cloud of ``layout`` whose field ``name`` (at offset 12) holds ``values``."""
    cloud = make_cloud(layout, len(values), seed=seed)
    data = np.frombuffer(cloud.data, np.uint8).copy()
    fmt = {f[0]: f[1] for f in layout.fields}[name]
    view = data.view(
        np.dtype({"names": [name], "formats": [fmt], "offsets": [12], "itemsize": layout.point_step})
    )
    view[name] = values
    cloud.data = data.tobytes()
    return cloud


def _xyz_and(name: str, fmt: str) -> Layout:
    return Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), (name, fmt, 12, 1)], 16)


@pytest.fixture(scope="module")
def odd_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("odd") / "odd.mcap"
    write_ros2_mcap(
        path,
        {
            "/luminar": [_with_field(_xyz_and("reflectance", "f4"), "reflectance", np.linspace(0, 2, 40), 1)],
            "/cc": [
                _with_field(_xyz_and("scalar_Intensity", "u2"), "scalar_Intensity", np.arange(40) * 1600, 2)
            ],
            "/neg": [_with_field(_xyz_and("intensity", "f4"), "intensity", np.linspace(-5, 5, 40), 3)],
        },
        chatter=0,
    )
    return path


def test_intensity_read_from_its_values(odd_log):
    """A 0..2 reflectance is read as 0..1, CloudCompare's scalar_Intensity is found and its 16-bit
    range used, and values no rule fits are labelled with a warning; rules say which rule."""
    plan, notes = _plan()
    items = {
        it.record.channel.topic: it for it in map(plan.prepare, _records(odd_log)) if it.points is not None
    }
    assert plan.rules == {
        "/luminar": "reflectance 0..1 (0..2: a reflectance, over 1 on retro-reflectors) x 255 -> 0..255",
        "/cc": "scalar_Intensity 0..65535 (within 0..65535: 16-bit) x 0.00389105 -> 0..255",
        "/neg": "intensity 0..255 (negative values (-5..5): no rule fits, 0..255 assumed) x 1 -> 0..255",
    }
    np.testing.assert_allclose(items["/luminar"].points[:, 3], np.linspace(0, 2, 40) * 255, rtol=1e-5)
    np.testing.assert_allclose(items["/cc"].points[:, 3], np.arange(40) * 1600 * 255 / 65535, rtol=1e-5)
    assert notes == [
        "warning: /neg: intensity field 'intensity': negative values (-5..5): no rule fits, 0..255 assumed; "
        "pass --intensity-scale to say the scale"
    ]


def test_info_says_the_intensity_rule(odd_log):
    from pipeline.info import format_info

    info = inspect_log(odd_log)
    by_topic = {t["topic"]: t["cloud"]["intensity"] for t in info["topics"]}
    assert by_topic["/luminar"] == {
        "field": "reflectance",
        "min": 0.0,
        "max": 2.0,
        "full_scale": 1.0,
        "rule": "0..2: a reflectance, over 1 on retro-reflectors",
        "fits": True,
    }
    text = format_info(info)
    assert (
        "  intensity: reflectance, values 0..2, read as 0..1 "
        "(0..2: a reflectance, over 1 on retro-reflectors)" in text
    )
    assert (
        "  intensity: scalar_Intensity, values 0..62400, read as 0..65535 (within 0..65535: 16-bit)" in text
    )
    assert "no rule fits, 0..255 assumed); warning: pass --intensity-scale to say the scale" in text
