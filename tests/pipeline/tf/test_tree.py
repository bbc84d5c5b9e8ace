"""The TF buffer (interpolation, chains, failures), TF messages from a real log, and the pose column."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harpnext.data import ScanDataset
from pipeline.cli import main
from pipeline.info import inspect_log
from pipeline.tf.messages import TfPoses, collect_tf
from pipeline.tf.tree import TfBuffer, quat_to_matrix, slerp

S = 1_000_000_000


def yaw_q(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_slerp_and_matrix():
    q0, q1 = np.array(yaw_q(0.0)), np.array(yaw_q(np.pi / 2))
    q = slerp(q0[None], q1[None], np.array([0.5]))
    np.testing.assert_allclose(quat_to_matrix(q)[0], rot_z(np.pi / 4), atol=1e-12)
    # shortest arc: -q is the same rotation
    q = slerp(q0[None], -q1[None], np.array([0.5]))
    np.testing.assert_allclose(quat_to_matrix(q)[0], rot_z(np.pi / 4), atol=1e-12)


def test_interpolated_chain_and_inverse():
    tf = TfBuffer()
    tf.add("map", "base_link", 0, (0, 0, 0), yaw_q(0.0), static=False)
    tf.add("map", "base_link", 2 * S, (2, 0, 0), yaw_q(np.pi / 2), static=False)
    tf.add("base_link", "lidar", 0, (1, 0, 2), yaw_q(0.0), static=True)
    assert tf.root("lidar") == "map" and tf.frames == ["base_link", "lidar", "map"]
    m = tf.lookup("map", "lidar", [S, 2 * S])
    assert m.shape == (2, 4, 4)
    base = np.eye(4)
    base[:3, :3], base[:3, 3] = rot_z(np.pi / 4), (1, 0, 0)
    lidar = np.eye(4)
    lidar[:3, 3] = (1, 0, 2)
    np.testing.assert_allclose(m[0], base @ lidar, atol=1e-12)
    # the other direction is the inverse; a sibling lookup goes through the common parent
    np.testing.assert_allclose(tf.lookup("lidar", "map", S)[0], np.linalg.inv(base @ lidar), atol=1e-12)
    tf.add("base_link", "imu", 0, (0, 1, 0), yaw_q(0.0), static=True)
    np.testing.assert_allclose(tf.lookup("imu", "lidar", S)[0][:3, 3], (1, -1, 2), atol=1e-12)


def test_failures_are_none():
    tf = TfBuffer(max_extrapolation_ns=S // 10)
    tf.add("map", "base_link", 0, (0, 0, 0), yaw_q(0.0), static=False)
    tf.add("map", "base_link", S, (1, 0, 0), yaw_q(0.0), static=False)
    assert tf.lookup("map", "base_link", 2 * S) is None  # far past the last transform
    assert tf.lookup("map", "base_link", S + S // 20) is not None  # held within the tolerance
    assert tf.lookup("map", "camera", 0) is None  # not in the tree
    notes: list[str] = []
    poses = TfPoses(tf, notes.append)
    assert poses("camera", 0, "/points") is None and poses("camera", 1, "/points") is None
    assert len(notes) == 1 and "pose column is null" in notes[0]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    d = tmp_path_factory.mktemp("drive")
    assert main(["synth", "-n", "2", "-o", str(d / "d.mcap"), "--dataset", str(d / "ds"), "-q"]) == 0
    return d


def test_tf_from_a_log_and_info(drive):
    tf = collect_tf(drive / "d.mcap")
    assert tf.root("lidar") == "map"
    info = inspect_log(drive / "d.mcap")
    edges = {(e["parent"], e["child"]): e["static"] for e in info["tf"]["edges"]}
    assert edges[("map", "base_link")] is False and edges[("base_link", "lidar")] is True
    # preset advice on the simulated drive (hdl32, as on the nuScenes car)
    lidar = next(t for t in info["topics"] if t["topic"] == "/lidar/points")
    assert lidar["cloud"]["best_preset"] == "nuscenes"


def test_pose_column_matches_the_simulators_truth(drive, tmp_path, capsys):
    from harpnext import Segmenter
    from pipeline.label import LabelOptions, run_label
    from tests.helpers.logs import make_weights
    from tests.helpers.training import MICRO_PRESET

    seg = Segmenter.from_weights(make_weights(tmp_path / "w.safetensors", MICRO_PRESET), device="cpu")
    out = tmp_path / "o.parquet"
    run_label(
        LabelOptions(input=drive / "d.mcap", output=out, topics=("/lidar/points",), quiet=True),
        segmenter=seg,
    )
    got, truth = ScanDataset(out, "x"), ScanDataset(drive / "ds", "train")
    poses = {got.read_scan(i)["timestamp_ns"]: got.read_scan(i)["pose"] for i in range(len(got))}
    assert len(poses) == len(truth) == 2
    for i in range(len(truth)):
        scan = truth.read_scan(i)
        np.testing.assert_allclose(poses[scan["timestamp_ns"]], scan["pose"], atol=1e-9)
    # the Parquet's label column scored against a ground truth (no network): itself, then the drive's
    capsys.readouterr()
    assert main(["evaluate", str(out), "--labels", "--truth", str(out), "--json", "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["oacc"] == 1.0
    assert main(["evaluate", str(out), "--labels", "--truth", str(drive / "ds"), "--json", "-q"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scans"] == 2 and 0.0 <= report["oacc"] < 1.0
