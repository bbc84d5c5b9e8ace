"""``harpnext convert nuscenes``: tiny real-format trees converted through the CLI, read back with
ScanDataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harpnext.data import ScanDataset
from pipeline.cli import main
from pipeline.convert.nuscenes import category_table, official_splits, quaternion_matrix
from tests.helpers.datasets import (
    NUSCENES_CATEGORIES,
    NUSCENES_EXPECTED,
    make_nuscenes,
    rot_z,
    tree_state,
)
from tests.helpers.shared import shared_samples

MINI = {
    "scene-0061": 3,
    "scene-0103": 2,
    "scene-0553": 2,
}  # official mini_train, mini_val, mini_train


def _expected_labels(raw: np.ndarray) -> np.ndarray:
    return np.array([NUSCENES_EXPECTED[int(r)] for r in raw], dtype=np.uint8)


def _by_frame(ds: ScanDataset) -> dict:
    return {(s["sequence"], s["frame_index"]): s for s in (ds.read_scan(i) for i in range(len(ds)))}


def test_mini_tree_converts_with_splits_labels_poses(tmp_path, capsys):
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    truth = make_nuscenes(root, MINI)
    before = tree_state(root)
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "--quiet"]) == 0
    assert tree_state(root) == before  # input untouched
    summary = capsys.readouterr().out
    assert "class histogram" in summary and "car" in summary

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["labelset"] == "nuscenes16" and manifest["dataset"] == "nuscenes"
    assert manifest["splits"]["train"]["scans"] == 5 and manifest["splits"]["val"]["scans"] == 2
    assert [f["sequence"] for f in manifest["splits"]["train"]["files"]] == [
        "scene-0061",
        "scene-0553",
    ]
    assert manifest["extra"]["source"]["version"] == "v1.0-mini"

    seen = 0
    all_labels = []
    for split in ("train", "val"):
        ds = ScanDataset(out, split=split)
        for (scene, k), scan in _by_frame(ds).items():
            t = truth["frames"][(scene, k)]
            np.testing.assert_array_equal(scan["points"], t["points"][:, :4])
            np.testing.assert_array_equal(scan["ring"], t["points"][:, 4].astype(np.uint16))
            np.testing.assert_array_equal(scan["label"], _expected_labels(t["raw"]))
            np.testing.assert_allclose(scan["pose"], t["pose"], atol=1e-9)
            assert scan["timestamp_ns"] == t["timestamp_us"] * 1000 and scan["frame_id"] == "LIDAR_TOP"
            all_labels.append(scan["label"])
            seen += 1
        # scans of a scene come in the order of its sample chain
        order = [(s["sequence"], s["frame_index"]) for s in (ds.read_scan(i) for i in range(len(ds)))]
        assert order == sorted(order)
    assert seen == 7  # keyframes only: sweeps and camera sample_data left out
    counts = np.bincount(np.concatenate(all_labels), minlength=256)
    assert list(manifest["histogram"].values()) == [int(c) for c in counts[:16]]
    assert manifest["ignored"] == counts[255]


def test_pose_moves_lidar_points_into_world(tmp_path):
    """ego_pose ∘ calibrated_sensor, checked on a point: lidar origin lands at ego_t + R_ego·lidar_t."""
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    make_nuscenes(root, {"scene-0061": 2})
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "-q"]) == 0
    scan = ScanDataset(out, "train").read_scan(1)
    ego_theta, ego_t = 0.3, np.array([105.0, 199.0, 0.1])
    origin = scan["pose"] @ np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(origin[:3], ego_t + rot_z(ego_theta) @ np.array([0.94, 0.0, 1.84]), atol=1e-9)
    forward = scan["pose"][:3, :3] @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(forward, [np.cos(0.32), np.sin(0.32), 0.0], atol=1e-9)


def test_bad_files_are_reported_skipped_and_counted(tmp_path, capsys):
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    truth = make_nuscenes(root, MINI)
    truncated = truth["frames"][("scene-0061", 1)]["points_file"]
    truncated.write_bytes(truncated.read_bytes()[:-7])
    mismatch = truth["frames"][("scene-0103", 0)]["labels_file"]
    mismatch.write_bytes(mismatch.read_bytes()[:-3])
    truth["frames"][("scene-0553", 1)]["points_file"].unlink()
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "-q"]) == 0
    captured = capsys.readouterr()
    assert "scene-0061 frame 1 skipped" in captured.err and "truncated" in captured.err
    assert "scene-0103 frame 0 skipped" in captured.err and "labels for" in captured.err
    assert "scene-0553 frame 1 skipped" in captured.err and "missing" in captured.err
    assert "3 skipped" in captured.out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scans"] == 4 and len(manifest["extra"]["skipped"]) == 3
    frames = sorted(_by_frame(ScanDataset(out, "train")))
    assert frames == [("scene-0061", 0), ("scene-0061", 2), ("scene-0553", 0)]


def test_resume_skips_finished_scenes_and_workers(tmp_path, capsys):
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    make_nuscenes(root, MINI)
    assert (
        main(
            [
                "convert",
                "nuscenes",
                str(root),
                "-o",
                str(out),
                "--scenes",
                "scene-0061,scene-0103",
                "-q",
            ]
        )
        == 0
    )
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scans"] == 5 and "scene-0553" not in json.dumps(manifest["splits"])
    first = (out / "train" / "scene-0061.parquet").stat().st_mtime_ns
    (out / "train" / ".scene-0553.parquet.tmp-999-deadbeef").write_bytes(b"left by a killed run")
    capsys.readouterr()
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "--workers", "2"]) == 0
    captured = capsys.readouterr()
    assert "already converted" in captured.err and "2 sequences from an earlier run" in captured.out
    assert (out / "train" / "scene-0061.parquet").stat().st_mtime_ns == first  # not rewritten
    assert not list((out / "train").glob(".*tmp*"))
    assert json.loads((out / "manifest.json").read_text())["scans"] == 7
    assert len(ScanDataset(out, "train")) == 5


def test_no_lidarseg_converts_unlabelled(tmp_path, capsys):
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    make_nuscenes(root, {"scene-0061": 2}, with_lidarseg=False)
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "-q"]) == 0
    assert "without labels" in capsys.readouterr().err
    ds = ScanDataset(out, "train")
    assert ds.read_scan(0)["label"] is None and (ds[0][1] == 255).all()
    assert ds.manifest["splits"]["train"]["labelled_scans"] == 0


@pytest.mark.parametrize(
    "make_bad, message",
    [
        (lambda root: None, "not a folder"),
        (lambda root: root.mkdir(), "no v1.0-"),
        (lambda root: (root / "v1.0-mini").mkdir(parents=True), "sensor.json is missing"),
    ],
)
def test_bad_root_is_one_line_error(tmp_path, capsys, make_bad, message):
    root = tmp_path / "nuscenes"
    make_bad(root)
    assert main(["convert", "nuscenes", str(root), "-o", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and message in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_corrupt_table_and_unknown_scene_are_errors(tmp_path, capsys):
    root = tmp_path / "nuscenes"
    make_nuscenes(root, {"scene-0061": 1})
    assert main(["convert", "nuscenes", str(root), "-o", str(tmp_path / "o"), "--scenes", "scene-9999"]) == 1
    assert "scene-9999" in capsys.readouterr().err
    sample = root / "v1.0-mini" / "sample.json"
    sample.write_text(sample.read_text()[:-20])
    assert main(["convert", "nuscenes", str(root), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and "sample.json" in err and ("truncated" in err or "corrupt" in err)


def test_official_split_lists():
    s = official_splits()
    assert (len(s["train"]), len(s["val"]), len(s["test"])) == (700, 150, 150)
    assert len(set(s["train"]) | set(s["val"]) | set(s["test"])) == 1000
    assert s["mini_train"] == [
        "scene-0061",
        "scene-0553",
        "scene-0655",
        "scene-0757",
        "scene-0796",
        "scene-1077",
        "scene-1094",
        "scene-1100",
    ]
    assert s["mini_val"] == ["scene-0103", "scene-0916"]
    assert "scene-0001" in s["train"] and "scene-0003" in s["val"] and "scene-0077" in s["test"]


def test_category_indices_are_matched_by_name(tmp_path):
    # a root whose category.json numbers classes differently still maps by name
    order = list(reversed(NUSCENES_CATEGORIES))
    path = tmp_path / "category.json"
    path.write_text(
        json.dumps([{"token": str(i), "name": n, "description": "", "index": i} for i, n in enumerate(order)])
    )
    table = category_table(path)
    assert table[order.index("vehicle.car")] == 3 and table[order.index("static.vegetation")] == 15
    assert table[order.index("noise")] == 255
    np.testing.assert_allclose(
        quaternion_matrix([0.0, 0.0, 0.0, 1.0]), np.diag([-1.0, -1.0, 1.0]), atol=1e-12
    )


def test_real_nuscenes_sweep_in_built_tables(tmp_path):
    samples = shared_samples()
    real = next((samples / "nuscenes" / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
    data = np.fromfile(real, dtype="<f4").reshape(-1, 5)
    root, out = tmp_path / "nuscenes", tmp_path / "out"
    make_nuscenes(root, {"scene-0061": 1}, with_lidarseg=False, points_override={("scene-0061", 0): data})
    assert main(["convert", "nuscenes", str(root), "-o", str(out), "-q"]) == 0
    ds = ScanDataset(out, "train")
    points, _labels = ds[0]
    assert points.shape == (34688, 4)
    np.testing.assert_array_equal(points, data[:, :4])
    scan = ds.read_scan(0)
    assert scan["ring"].max() == 31 and scan["intensity"].min() >= 0 and scan["intensity"].max() <= 255


def test_json_tables_stream_across_chunk_boundaries(tmp_path):
    from harpnext.errors import InputError
    from pipeline.convert.common import iter_json_array

    rows = [
        {"token": f"t{i}", "translation": [i * 0.5, -1e-3, 2.0], "name": "é" * (i % 7)} for i in range(300)
    ]
    path = tmp_path / "t.json"
    for indent in (None, 2):
        path.write_text(json.dumps(rows, indent=indent))
        for chunk in (5, 64, 1 << 20):
            assert list(iter_json_array(path, chunk_size=chunk)) == rows
    path.write_text(" [ ]\n")
    assert list(iter_json_array(path, chunk_size=2)) == []
    path.write_text(json.dumps(rows)[:-50])
    with pytest.raises(InputError, match="truncated"):
        list(iter_json_array(path, chunk_size=64))
    path.write_text('{"token": 1}')
    with pytest.raises(InputError, match="not a JSON array"):
        list(iter_json_array(path))
