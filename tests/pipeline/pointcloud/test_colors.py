"""Class colours in labelled clouds: packed ``rgb`` in PointCloud2, red/green/blue/alpha in foxglove."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from harpnext.data.labelsets import get_labelset
from pipeline.pointcloud import FoxgloveJsonCodec, PointCloud2Codec
from pipeline.pointcloud.colors import IGNORE_COLOR, color_fields, color_table, pack_rgb, unpack_rgb
from tests.helpers.logs import (
    make_cloud,
    make_weights,
    read_mcap,
    write_foxglove_json_mcap,
    write_ros2_mcap,
)
from tests.helpers.scene import CAR, ROAD, label_scene, write_scene_log
from tests.helpers.training import MICRO_PRESET

NUSC = get_labelset("nuscenes16")


def test_packed_rgb_holds_the_bits_of_0x00rrggbb():
    rgb = np.array([[255, 158, 0], [0, 207, 191], [1, 2, 3]], np.uint8)
    packed = pack_rgb(rgb)
    assert packed.dtype == np.float32
    assert packed.view(np.uint32).tolist() == [0xFF9E00, 0x00CFBF, 0x010203]
    assert np.array_equal(unpack_rgb(packed), rgb)


def test_color_table_has_every_class_and_one_neutral_colour():
    table = color_table(NUSC.colors)
    assert table.shape == (256, 3) and table.dtype == np.uint8
    assert [tuple(table[i]) for i in range(16)] == list(NUSC.colors)
    assert (table[16:] == IGNORE_COLOR).all()


def _decode_labelled(topic_msgs):
    codec = PointCloud2Codec(cdr=True)
    return [codec.decode(m) for m in topic_msgs]


def test_labelled_pointcloud2_carries_class_rgb(tmp_path):
    src = write_scene_log(tmp_path / "scene.mcap", scans=1)
    out = label_scene(src, tmp_path / "labelled.mcap")
    msgs = read_mcap(out)["messages"]
    clouds = _decode_labelled([m[6] for m in msgs if m[0] == "/lidar/points/labelled"])
    (cloud,) = clouds
    assert cloud.field_names[-3:] == ("label", "score", "rgb")
    rgb_field = cloud.fields[-1]
    assert rgb_field.dtype == np.dtype("<f4") and rgb_field.offset % 4 == 0
    labels, rgb = cloud.column("label"), unpack_rgb(cloud.column("rgb"))
    assert {CAR, ROAD} <= set(np.unique(labels).tolist())
    assert np.array_equal(rgb, color_table(NUSC.colors)[labels])
    assert tuple(rgb[labels == CAR][0]) == NUSC.colors[CAR]
    meta = read_mcap(out)["metadata"]["harpnext"]
    assert "rgb" in meta["color_fields"] and meta["device"] == "cpu" and meta["precision"] == "fp32"


def test_no_color_leaves_the_fields_out(tmp_path):
    src = write_scene_log(tmp_path / "scene.mcap", scans=1, truth=False)
    out = label_scene(src, tmp_path / "labelled.mcap", color=False)
    msgs = read_mcap(out)["messages"]
    (cloud,) = _decode_labelled([m[6] for m in msgs if m[0] == "/lidar/points/labelled"])
    assert cloud.field_names[-2:] == ("label", "score") and "rgb" not in cloud.field_names


def test_ignored_points_get_the_neutral_colour_and_point_bytes_travel(tmp_path):
    src = tmp_path / "padded.mcap"
    write_ros2_mcap(src, {"/p": [make_cloud("padded", 40, nan_every=0)]}, chatter=0, attachment=False)
    (raw,) = [m[6] for m in read_mcap(src)["messages"] if m[0] == "/p"]
    codec = PointCloud2Codec(cdr=True)
    decoded = codec.decode(raw)
    labels = np.array([255, CAR] * 20, np.uint8)
    extra = color_fields("ros2", labels, color_table(NUSC.colors))
    back = codec.decode(codec.encode(decoded, labels, np.ones(40, np.float32), extra))
    rgb = unpack_rgb(back.column("rgb"))
    assert (rgb[labels == 255] == IGNORE_COLOR).all()
    assert (rgb[labels == CAR] == NUSC.colors[CAR]).all()
    step = decoded.point_step
    old = np.frombuffer(bytes(decoded.raw), np.uint8).reshape(40, step)
    new = np.frombuffer(bytes(back.raw), np.uint8).reshape(40, back.point_step)
    assert np.array_equal(new[:, :step], old)  # every original byte, padding included


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", MICRO_PRESET)


def test_foxglove_json_gets_rgba_fields_and_uncertainty_gets_entropy(tmp_path, weights):
    """The real network (random weights): foxglove output carries red/green/blue/alpha and entropy;
    the harpnext record holds each scan's mean score and low-score share."""
    from pipeline.cli import main

    src = tmp_path / "fox.mcap"
    write_foxglove_json_mcap(src, {"/fox": [make_cloud("plain", 300, seed=1, stamp_ns=10**18)]})
    out = tmp_path / "labelled.mcap"
    assert main(["label", str(src), "-o", str(out), "-w", str(weights), "--uncertainty", "-q"]) == 0
    data = read_mcap(out)
    fox = [m for m in data["messages"] if m[0] == "/fox/labelled"]
    assert len(fox) == 1
    codec = FoxgloveJsonCodec()
    cloud = codec.decode(fox[0][6])
    names = cloud.field_names
    assert names[-7:] == ("label", "score", "red", "green", "blue", "alpha", "entropy")
    labels = cloud.column("label")
    rgb = np.stack([cloud.column(c) for c in ("red", "green", "blue")], 1)
    assert np.array_equal(rgb, color_table(NUSC.colors)[labels])
    assert (cloud.column("alpha") == 255).all()
    ent = cloud.column("entropy")
    assert ent.dtype == np.float32 and (ent >= 0).all() and (ent <= 1.0 + 1e-6).all()
    msg = json.loads(fox[0][6])
    assert {f["name"]: f["type"] for f in msg["fields"]}["red"] == 1  # UINT8
    meta = data["metadata"]["harpnext"]
    unc = json.loads(meta["uncertainty"])
    rows = unc["topics"]["/fox"]
    assert unc["threshold"] == 0.5 and len(rows) == 1
    scores = cloud.column("score")[labels != 255]
    assert rows[0][1] == pytest.approx(float(scores.mean()), abs=1e-4)
    assert rows[0][2] == pytest.approx(float((scores < 0.5).mean()), abs=1e-4)


def test_parquet_rows_carry_mean_score_and_low_share(tmp_path):
    src = write_scene_log(tmp_path / "scene.mcap", scans=2, truth=False)
    out = label_scene(src, tmp_path / "labelled.parquet", uncertainty=True)
    t = pq.read_table(out)
    assert t.schema.field("mean_score").nullable and t.schema.field("entropy").nullable
    means = t.column("mean_score").to_pylist()
    scores = [np.asarray(s) for s in t.column("score").to_pylist()]
    assert means == pytest.approx([float(s.mean()) for s in scores], abs=1e-5)
    assert t.column("low_score_share").to_pylist() == pytest.approx([float((s < 0.5).mean()) for s in scores])
    assert len(t.column("entropy")[0].as_py()) == len(scores[0])
    assert pq.read_schema(out).metadata[b"harpnext.device"] == b"cpu"


def test_the_foxglove_layout_colours_the_labelled_topic_by_its_rgb_field(tmp_path):
    """examples/foxglove-labelled-layout.json names a field the labelled built-in topic really has."""
    from pathlib import Path

    layout = json.loads(
        (Path(__file__).parents[3] / "examples" / "foxglove-labelled-layout.json").read_text()
    )
    panels = {k: v for k, v in layout["configById"].items() if k.startswith("3D!")}
    (panel,) = panels.values()
    settings = panel["topics"]["/lidar/points/labelled"]
    assert settings["colorMode"] == "rgb" and settings["visible"]
    src = write_scene_log(tmp_path / "scene.mcap", scans=1, truth=False)  # the built-in drive's topic name
    out = label_scene(src, tmp_path / "labelled.mcap")
    (cloud,) = _decode_labelled(
        [m[6] for m in read_mcap(out)["messages"] if m[0] == "/lidar/points/labelled"]
    )
    assert settings["colorField"] in cloud.field_names
