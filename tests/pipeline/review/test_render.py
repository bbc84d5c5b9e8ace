"""``harpnext render``: PNGs read back with Pillow; class colours at known points of the scene."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from harpnext.data.labelsets import get_labelset
from pipeline.cli import main
from pipeline.review.render import bev_pixel
from tests.helpers.scene import CAR, CAR_XY, DISAGREE_XY, ROAD, TERRAIN, label_scene, write_scene_log

COLORS = get_labelset("nuscenes16").colors


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    src = write_scene_log(d / "scene.mcap", scans=3)
    return {
        "mcap": label_scene(src, d / "labelled.mcap"),
        "parquet": label_scene(src, d / "labelled.parquet"),
    }


def _pixel(img: Image.Image, panel: dict, xy: tuple[float, float]) -> tuple[int, int, int]:
    """The colour at world (x, y) in a BEV panel (the 2x2 point splat starts at the point's pixel)."""
    row, col = bev_pixel(np.array([xy[0]]), np.array([xy[1]]), panel["extent_m"], panel["size"])
    return img.getpixel((panel["left"] + int(col[0]), panel["top"] + int(row[0])))[:3]


def _panels(img: Image.Image) -> dict:
    return json.loads(img.text["harpnext.panels"])


def test_render_with_truth_has_three_columns_and_class_colours(scene, tmp_path):
    out = tmp_path / "scan.png"
    assert main(["render", str(scene["mcap"]), "-o", str(out), "--scan", "1", "--extent", "40"]) == 0
    img = Image.open(out)
    img.load()
    panels = _panels(img)
    assert set(panels) == {
        "bev_truth",
        "bev_prediction",
        "bev_disagreement",
        "range_truth",
        "range_prediction",
        "range_disagreement",
    }
    p = panels["bev_prediction"]
    assert p["size"] == 480 and p["extent_m"] == 40.0
    assert img.size[0] >= 3 * 480 and img.size[1] >= 480 + 128
    assert _pixel(img, p, CAR_XY) == COLORS[CAR]
    assert _pixel(img, panels["bev_truth"], CAR_XY) == COLORS[CAR]
    assert _pixel(img, p, (20.0, -20.0)) == COLORS[ROAD]
    # the rule calls the far-left ground terrain; the truth says driveable_surface: marked red
    assert _pixel(img, p, DISAGREE_XY) == COLORS[TERRAIN]
    assert _pixel(img, panels["bev_truth"], DISAGREE_XY) == COLORS[ROAD]
    assert _pixel(img, panels["bev_disagreement"], DISAGREE_XY) == (255, 40, 40)
    assert _pixel(img, panels["bev_disagreement"], CAR_XY) == (90, 90, 90)
    # the range images show the classes too (car straight ahead sits in the middle column)
    rng = np.asarray(img.convert("RGB"))
    r = panels["range_prediction"]
    crop = rng[r["top"] : r["top"] + r["height"], r["left"] : r["left"] + r["width"]].reshape(-1, 3)
    present = {tuple(c) for c in np.unique(crop, axis=0)}
    assert {COLORS[CAR], COLORS[ROAD], COLORS[TERRAIN]} <= present


def test_render_parquet_has_prediction_only(scene, tmp_path):
    out = tmp_path / "scan.png"
    assert main(["render", str(scene["parquet"]), "-o", str(out), "--time", "0.15", "--size", "200"]) == 0
    img = Image.open(out)
    img.load()
    panels = _panels(img)
    assert set(panels) == {"bev_prediction", "range_prediction"}
    assert panels["bev_prediction"]["size"] == 200
    assert _pixel(img, panels["bev_prediction"], CAR_XY) == COLORS[CAR]


def test_render_every_writes_one_png_per_scan_named_after_log_topic_time(scene, tmp_path):
    out = tmp_path / "pngs"
    assert main(["render", str(scene["mcap"]), "-o", str(out), "--every", "2", "--size", "96"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == 2 and all(
        n.startswith("labelled_lidar_points_") and n.endswith(".png") for n in names
    )
    for p in out.iterdir():
        with Image.open(p) as im:
            assert im.format == "PNG"


def test_render_bad_requests_fail_in_one_line_and_write_nothing(scene, tmp_path, capsys):
    out = tmp_path / "scan.png"
    assert main(["render", str(scene["mcap"]), "-o", str(out), "--scan", "7"]) == 1
    assert not out.exists()
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "no scan 7" in err and "\n" not in err
    assert main(["render", str(tmp_path / "nope.mcap"), "-o", str(out)]) == 1
    assert main(["render", str(scene["mcap"]), "-o", str(out), "--scan", "1", "--every", "2"]) == 2
    assert not out.exists()


def test_older_parquet_without_the_uncertainty_columns_still_renders_and_exports(scene, tmp_path):
    import pyarrow.parquet as pq

    table = pq.read_table(scene["parquet"])
    old = table.drop_columns(["mean_score", "low_score_share", "entropy"])
    path = tmp_path / "old.parquet"
    pq.write_table(old, path)
    out = tmp_path / "old.png"
    assert main(["render", str(path), "-o", str(out), "--size", "120"]) == 0
    img = Image.open(out)
    img.load()
    assert _pixel(img, _panels(img)["bev_prediction"], CAR_XY) == COLORS[CAR]
    assert main(["export", str(path), "--to", "pcd", "-o", str(tmp_path / "pcd"), "--review", "1"]) == 0


def test_parquet_scan_with_a_null_coordinate_is_an_input_error(scene, tmp_path, capsys):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(scene["parquet"])
    x = table.column("x").to_pylist()
    x[0] = None
    path = tmp_path / "null_x.parquet"
    pq.write_table(
        table.set_column(table.schema.get_field_index("x"), "x", pa.array(x, table.schema.field("x").type)),
        path,
    )
    capsys.readouterr()
    assert main(["render", str(path), "-o", str(tmp_path / "x.png")]) == 1
    err = capsys.readouterr().err
    assert "null x column" in err and "Traceback" not in err


def test_a_long_title_wraps_within_the_picture(scene, tmp_path):
    import shutil

    from PIL import ImageDraw

    from pipeline.review.render import _PAD, _TITLE_LINE, _font, title_lines

    log = tmp_path / ("2024-05-17-14-32-08_vehicle-07_downtown-loop-northbound_" + "x" * 60 + ".mcap")
    shutil.copy(scene["parquet"], log.with_suffix(".parquet"))
    out = tmp_path / "scan.png"
    assert main(["render", str(log.with_suffix(".parquet")), "-o", str(out)]) == 0
    img = Image.open(out)
    img.load()
    width = img.size[0]
    title = f"{log.with_suffix('.parquet').name}  /points  scan 0  log time 12.300 s  mean score 0.81"
    # the title as render_job.frame_title writes it, wrapped to the picture: every line fits
    font = _font(16)
    lines = title_lines(title, font, width - 2 * _PAD)
    assert len(lines) > 1 and "".join(lines).replace(" ", "") == title.replace(" ", "")
    draw = ImageDraw.Draw(Image.new("RGB", (width, 100)))
    assert all(draw.textbbox((_PAD, 0), line, font=font)[2] <= width - _PAD for line in lines)
    # the rendered title band has no text in its right margin, and the panels sit below its lines
    band = np.asarray(img.convert("RGB"))[: 5 + 2 * _TITLE_LINE]
    assert (band[:, width - _PAD + 1 :] == (18, 18, 22)).all()
    assert (band[:, : width // 2] != (18, 18, 22)).any(axis=-1).sum() > 0
    assert min(p["top"] for p in _panels(img).values()) >= 5 + 2 * _TITLE_LINE
