"""``harpnext convert semantickitti``: tiny real-format trees converted through the CLI, read back with
ScanDataset."""

from __future__ import annotations

import json
import shutil

import numpy as np

from harpnext.data import ScanDataset
from pipeline.cli import main
from tests.helpers.datasets import KITTI_EXPECTED, make_semantickitti, tree_state
from tests.helpers.shared import shared_samples

SEQS = {"00": 3, "08": 2, "11": 2}


def _expected(semantic: np.ndarray) -> np.ndarray:
    return np.array([KITTI_EXPECTED[int(v)] for v in semantic], dtype=np.uint8)


def _scans(ds: ScanDataset) -> dict:
    return {(s["sequence"], s["frame_index"]): s for s in (ds.read_scan(i) for i in range(len(ds)))}


def test_tree_converts_with_splits_labels_poses_times(tmp_path, capsys):
    root, out = tmp_path / "kitti", tmp_path / "out"
    truth = make_semantickitti(root, SEQS)
    before = tree_state(root)
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    assert tree_state(root) == before
    assert "class histogram of semantickitti19" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert {k: v["scans"] for k, v in manifest["splits"].items()} == {
        "train": 3,
        "val": 2,
        "test": 2,
    }
    assert (
        manifest["splits"]["test"]["labelled_scans"] == 0
        and manifest["splits"]["train"]["labelled_scans"] == 3
    )
    labels = []
    for split in ("train", "val", "test"):
        ds = ScanDataset(out, split)
        for key, scan in _scans(ds).items():
            t = truth["frames"][key]
            np.testing.assert_array_equal(scan["points"], t["points"])
            np.testing.assert_allclose(scan["pose"], t["pose"], atol=1e-9)
            assert scan["timestamp_ns"] == round(t["time"] * 1e9) and scan["frame_id"] == "velodyne"
            assert scan["ring"] is None
            if t["semantic"] is None:
                assert scan["label"] is None
            else:
                np.testing.assert_array_equal(
                    scan["label"], _expected(t["semantic"])
                )  # instance bits dropped
                labels.append(scan["label"])
    counts = np.bincount(np.concatenate(labels), minlength=256)
    assert list(manifest["histogram"].values()) == [int(c) for c in counts[:19]]
    assert manifest["ignored"] == counts[255]


def test_lidar_pose_is_inv_tr_pose_tr(tmp_path):
    """A static point seen from LiDAR frames 0 and 1 must agree with the camera odometry of poses.txt."""
    root, out = tmp_path / "kitti", tmp_path / "out"
    truth = make_semantickitti(root, {"00": 2})
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    ds = ScanDataset(out, "train")
    np.testing.assert_allclose(ds.read_scan(0)["pose"], np.eye(4), atol=1e-9)  # camera pose 0 is identity
    pose1 = ds.read_scan(1)["pose"]
    tr, cam1 = truth["tr"], truth["frames"][("00", 1)]["camera_pose"]
    p0 = np.array([4.0, -2.0, 0.5, 1.0])  # in LiDAR frame 0 (= world)
    p1 = np.linalg.inv(pose1) @ p0  # the same point in LiDAR frame 1
    np.testing.assert_allclose(tr @ p1, np.linalg.inv(cam1) @ tr @ p0, atol=1e-9)  # same, in camera frames
    assert pose1[0, 3] > 1.0  # the camera moved 1.2 m forward (its z) = LiDAR x


def test_bad_files_skipped_counted_and_resume(tmp_path, capsys):
    root, out = tmp_path / "kitti", tmp_path / "out"
    truth = make_semantickitti(root, SEQS)
    bad_bin = truth["frames"][("00", 1)]["points_file"]
    bad_bin.write_bytes(bad_bin.read_bytes()[:-5])
    short = truth["frames"][("08", 0)]["labels_file"]
    short.write_bytes(short.read_bytes()[:-8])
    truth["frames"][("00", 2)]["labels_file"].unlink()
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q", "--workers", "2"]) == 0
    captured = capsys.readouterr()
    assert "00 frame 1 skipped" in captured.err and "truncated" in captured.err
    assert "08 frame 0 skipped" in captured.err and "labels for" in captured.err
    assert "00 frame 2 skipped" in captured.err and "label file missing" in captured.err
    assert "3 skipped" in captured.out
    assert sorted(_scans(ScanDataset(out, "train"))) == [("00", 0)]
    # resume: a re-run rewrites nothing and still reports the earlier skips
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")}
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    captured = capsys.readouterr()
    assert "3 sequences from an earlier run" in captured.out and "3 skipped" in captured.out
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")} == mtimes


def test_sequences_option_and_errors(tmp_path, capsys):
    root, out = tmp_path / "kitti", tmp_path / "out"
    make_semantickitti(root, SEQS)
    assert (
        main(
            [
                "convert",
                "semantickitti",
                str(root / "sequences"),
                "-o",
                str(out),
                "--sequences",
                "8",
                "-q",
            ]
        )
        == 0
    )
    assert list(json.loads((out / "manifest.json").read_text())["splits"]) == ["val"]
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "--sequences", "05"]) == 1
    assert "05" in capsys.readouterr().err
    assert main(["convert", "semantickitti", str(tmp_path / "missing"), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err
    (root / "sequences" / "00" / "calib.txt").write_text("P0: 1 2 3\n")
    assert main(["convert", "semantickitti", str(root), "-o", str(tmp_path / "o2")]) == 1
    assert "Tr" in capsys.readouterr().err
    assert main(["convert", "semantickitti", str(root), "-o", str(root / "inside")]) == 1
    assert "inside the input" in capsys.readouterr().err


def test_real_sample_without_poses(tmp_path, capsys):
    samples = shared_samples()
    src = samples / "semantickitti"
    root, out = tmp_path / "kitti", tmp_path / "out"
    shutil.copytree(src, root)
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    assert "poses are null" in capsys.readouterr().err
    ds = ScanDataset(out, "train")
    points, labels = ds[0]
    raw_points = np.fromfile(src / "sequences/00/velodyne/000000.bin", dtype="<f4").reshape(-1, 4)
    raw = np.fromfile(src / "sequences/00/labels/000000.label", dtype="<u4") & 0xFFFF
    assert points.shape == (50, 4)
    np.testing.assert_array_equal(points, raw_points)
    np.testing.assert_array_equal(labels, _expected(raw))
    assert ds.read_scan(0)["pose"] is None


def test_corrupt_finished_file_is_an_input_error(tmp_path, capsys):
    root, out = tmp_path / "kitti", tmp_path / "out"
    make_semantickitti(root, {"00": 1})
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    (out / "train" / "00.parquet").write_bytes(b"PAR1 not really")
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 1
    assert "delete it" in capsys.readouterr().err
