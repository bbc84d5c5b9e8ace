"""``--temporal`` on scan folders and Parquet: the poses the dataset stores, before registration."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from harpnext.data import DatasetWriter
from pipeline.label import LabelOptions, run_label
from pipeline.label.dataset_poses import DatasetPoses
from pipeline.sources.scan_files import ScanFilesSource
from pipeline.synth import Drive
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_PRESET

#: velodyne -> camera of a KITTI calib.txt: the camera's axes (z ahead, x right, y down) plus an offset
TR = np.array([[0.0, -1.0, 0.0, 0.1], [0.0, 0.0, -1.0, -0.2], [1.0, 0.0, 0.0, -0.3], [0.0, 0.0, 0.0, 1.0]])


def _scans(n: int, points: int = 4000):
    drive = Drive(0, n, "vlp16")
    return [(s, s.points[:: max(1, len(s.points) // points)]) for s in drive.scans()]


def _kitti_sequence(root, scans):
    """``sequences/00`` with velodyne/*.bin, poses.txt (camera poses) and calib.txt (Tr)."""
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    rows = []
    for k, (scan, pts) in enumerate(scans):
        out = pts.copy()
        out[:, 3] /= 255.0
        out.astype(np.float32).tofile(seq / "velodyne" / f"{k:06d}.bin")
        rows.append(" ".join(f"{v:.12e}" for v in (TR @ scan.sensor_pose @ np.linalg.inv(TR))[:3].ravel()))
    (seq / "poses.txt").write_text("\n".join(rows) + "\n")
    (seq / "calib.txt").write_text(
        "P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(map(str, TR[:3].ravel()))
    )
    return seq


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A random MICRO network (8 x 32 image): the poses are under test, not the network."""
    return make_weights(tmp_path_factory.mktemp("w") / "micro.safetensors", MICRO_PRESET)


def test_kitti_poses_are_the_lidar_poses_of_poses_txt_and_calib(tmp_path):
    scans = _scans(3, 200)
    seq = _kitti_sequence(tmp_path, scans)
    source = ScanFilesSource(seq)
    records = list(source.records())
    poses = DatasetPoses(source)
    for rec, (scan, _) in zip(records, scans, strict=True):
        np.testing.assert_allclose(poses(rec.channel.topic, rec.sequence), scan.sensor_pose, atol=1e-9)
    (seq / "poses.txt").unlink()  # without poses.txt the sequence has no dataset poses
    bare = ScanFilesSource(seq)
    rec = next(iter(bare.records()))
    assert DatasetPoses(bare)(rec.channel.topic, rec.sequence) is None


def test_temporal_on_a_kitti_folder_uses_its_poses(tmp_path, weights):
    seq = _kitti_sequence(tmp_path, _scans(3))
    out = tmp_path / "out.mcap"
    run_label(LabelOptions(seq, out, weights=weights, device="cpu", precision="fp32", quiet=True, temporal=1))
    with open(out, "rb") as f:
        meta = {r.name: r.metadata for r in make_reader(f).iter_metadata()}["harpnext"]
    assert json.loads(meta["pose_source"]) == {"/sequences/00": "dataset"}
    assert json.loads(meta["pose_fallbacks"]) == {}


def test_temporal_on_scan_parquet_uses_its_pose_column_and_records_it(tmp_path, weights):
    writer = DatasetWriter(tmp_path / "ds", labelset="nuscenes16", dataset="synth")
    with writer.sequence(split="train", sequence="drive") as seq:
        for scan, pts in _scans(3):
            seq.add(
                frame_index=scan.index,
                timestamp_ns=scan.stamp_ns,
                frame_id="lidar",
                points=pts,
                pose=scan.sensor_pose,
            )
    writer.finish()
    parquet = tmp_path / "ds" / "train" / "drive.parquet"
    out = tmp_path / "out.parquet"
    opts = {"weights": weights, "device": "cpu", "precision": "fp32", "quiet": True}
    run_label(LabelOptions(parquet, out, tta=2, temporal=1, **opts))
    meta = pq.read_metadata(out).metadata
    assert json.loads(meta[b"harpnext.pose_source"]) == {"/train/drive": "dataset"}
    assert json.loads(meta[b"harpnext.temporal_offsets"]) == {"/train/drive": [5]}
    assert meta[b"harpnext.tta_views"] == b"2" and json.loads(meta[b"harpnext.pose_fallbacks"]) == {}
