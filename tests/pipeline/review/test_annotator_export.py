"""``harpnext export LOG --to pcd|segments``: PCD read back with a header check, Segments.ai JSON
checked against its documented fields, the review order, and the export group's dispatch."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from harpnext.data.labelsets import get_labelset
from pipeline.cli import main
from pipeline.commands.export import ExportGroup
from pipeline.pointcloud.colors import unpack_rgb
from pipeline.review.labelled_log import iter_frames, open_labelled
from tests.helpers.scene import CAR, label_scene, write_scene_log

NUSC = get_labelset("nuscenes16")
HEADER = [
    "# .PCD v0.7 - Point Cloud Data file format",
    "VERSION 0.7",
    "FIELDS x y z intensity label rgb score",
    "SIZE 4 4 4 4 4 4 4",
    "TYPE F F F F U F F",
    "COUNT 1 1 1 1 1 1 1",
]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    return label_scene(write_scene_log(d / "scene.mcap", scans=3), d / "drive.mcap")


def read_pcd(path):
    """(header dict, points) of a binary PCD, parsed from its header alone."""
    raw = path.read_bytes()
    header, pos = {}, 0
    while True:
        end = raw.index(b"\n", pos)
        line = raw[pos:end].decode("ascii")
        pos = end + 1
        if not line.startswith("#"):
            key, _, value = line.partition(" ")
            header[key] = value
        if line.startswith("DATA"):
            break
    names = header["FIELDS"].split()
    kinds = {"F": "f", "U": "u", "I": "i"}
    dt = np.dtype(
        [
            (n, "<" + kinds[t] + s)
            for n, t, s in zip(names, header["TYPE"].split(), header["SIZE"].split(), strict=True)
        ]
    )
    n = int(header["POINTS"])
    assert len(raw) - pos == n * dt.itemsize  # no trailing or missing bytes
    return header, raw, np.frombuffer(raw, dt, count=n, offset=pos)


def test_pcd_export_of_every_scan(labelled, tmp_path):
    out = tmp_path / "pcd"
    assert main(["export", str(labelled), "--to", "pcd", "-o", str(out)]) == 0
    frames = list(iter_frames(open_labelled(labelled), truth=False))
    files = sorted(out.glob("*.pcd"))
    assert [p.name for p in files] == sorted(f"drive__lidar_points__{f.log_time_ns}.pcd" for f in frames)
    for f in frames:
        header, raw, pts = read_pcd(out / f"drive__lidar_points__{f.log_time_ns}.pcd")
        assert raw.decode("latin-1").split("\n")[:6] == HEADER
        n = len(f.labels)
        assert header["WIDTH"] == str(n) and header["HEIGHT"] == "1" and header["POINTS"] == str(n)
        assert header["VIEWPOINT"] == "0 0 0 1 0 0 0" and header["DATA"] == "binary"
        np.testing.assert_array_equal(np.stack([pts["x"], pts["y"], pts["z"]], 1), f.xyz)
        np.testing.assert_array_equal(pts["label"], f.labels)
        np.testing.assert_array_equal(pts["score"], f.scores)
        np.testing.assert_array_equal(pts["intensity"], f.intensity)
        rgb = unpack_rgb(pts["rgb"])
        assert (rgb[pts["label"] == CAR] == NUSC.colors[CAR]).all()


def test_segments_export_of_the_scans_to_review(labelled, tmp_path):
    out = tmp_path / "seg"
    assert main(["export", str(labelled), "--to", "segments", "-o", str(out), "--review", "2"]) == 0
    review = json.loads((out / "review.json").read_text())["scans"]
    # the scene's intensity (so the rule's score) falls with the scan index: the last scans come first
    frames = list(iter_frames(open_labelled(labelled), truth=False))
    assert [s["log_time_ns"] for s in review] == [frames[2].log_time_ns, frames[1].log_time_ns]
    assert review[0]["mean_score"] < review[1]["mean_score"]
    cats = json.loads((out / "segments_categories.json").read_text())
    assert cats["format_version"] == "0.1"
    assert [c["name"] for c in cats["categories"]] == list(NUSC.class_names)
    assert [c["id"] for c in cats["categories"]] == list(range(1, 17))
    assert all(len(c["color"]) == 3 for c in cats["categories"])
    by_time = {f.log_time_ns: f for f in frames}
    for s in review:
        f = by_time[s["log_time_ns"]]
        name = f"drive__lidar_points__{f.log_time_ns}"
        assert sorted(s["files"]) == [f"{name}.pcd", f"{name}.segments.json"]
        label = json.loads((out / f"{name}.segments.json").read_text())
        assert set(label) == {"format_version", "annotations", "point_annotations"}
        assert label["format_version"] == "0.1"
        ids = label["point_annotations"]
        assert len(ids) == len(f.labels)  # one object id per point, in point order
        expect = np.where(f.labels == 255, 0, f.labels.astype(np.int64) + 1)
        assert ids == expect.tolist()
        objects = {a["id"]: a["category_id"] for a in label["annotations"]}
        assert set(objects) == set(ids) - {0}
        assert set(objects.values()) <= {c["id"] for c in cats["categories"]}
        assert all(objects[i] - 1 == c for i, c in zip(ids, f.labels.tolist(), strict=True) if i)
        read_pcd(out / f"{name}.pcd")


def test_export_refuses_to_overwrite_and_bad_input(labelled, tmp_path, capsys):
    out = tmp_path / "pcd"
    assert main(["export", str(labelled), "--to", "pcd", "-o", str(out), "--review", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["export", str(labelled), "--to", "pcd", "-o", str(out), "--review", "1"]) == 1
    assert "exists" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["export", str(labelled), "--to", "ply", "-o", str(out)]) == 2
    assert main(["export", str(tmp_path / "missing.mcap"), "--to", "pcd", "-o", str(out)]) == 1


def test_export_group_dispatches_subcommands_and_falls_back_to_a_log():
    """A registered subcommand (like the coming `export onnx`) wins; any other first argument is a LOG."""
    app = typer.Typer(cls=ExportGroup)
    seen = []

    @app.command("scans", hidden=True)
    def scans(log: str, to: str = typer.Option("pcd", "--to")):
        seen.append(("scans", log, to))

    @app.command("onnx")
    def onnx(weights: str):
        seen.append(("onnx", weights))

    runner = CliRunner()
    assert runner.invoke(app, ["onnx", "w.safetensors"]).exit_code == 0
    assert runner.invoke(app, ["drive.mcap", "--to", "segments"]).exit_code == 0
    assert runner.invoke(app, ["--to", "pcd", "drive.mcap"]).exit_code == 0
    assert seen == [
        ("onnx", "w.safetensors"),
        ("scans", "drive.mcap", "segments"),
        ("scans", "drive.mcap", "pcd"),
    ]
