"""``harpnext label`` / ``info`` / ``evaluate`` on scan files and datasets, and the output layouts.

A fresh random network labels the scans: these tests check layouts, bytes and counts, never quality.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from harpnext import Segmenter
from harpnext.data import ScanDataset
from harpnext.data.writer import DatasetWriter
from harpnext.inference.weights_file import save_weights
from harpnext.resources import load_json
from pipeline.cli import main
from pipeline.info import inspect_log
from pipeline.label import LabelOptions, run_label
from pipeline.sources import detect_container, open_source
from tests.helpers.datasets import make_nuscenes
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_KITTI_PRESET, MICRO_PRESET

RNG = np.random.default_rng(3)
N = 500


def _scan(n: int = N) -> np.ndarray:
    pts = np.zeros((n, 4), dtype=np.float32)
    pts[:, :3] = RNG.normal(scale=12.0, size=(n, 3))
    pts[:, 3] = RNG.uniform(0, 1, n)
    return pts


@pytest.fixture(scope="module")
def kitti_seg(tmp_path_factory):
    path = make_weights(tmp_path_factory.mktemp("w") / "kitti.safetensors", MICRO_KITTI_PRESET)
    return Segmenter.from_weights(path, device="cpu")


@pytest.fixture(scope="module")
def nus_seg(tmp_path_factory):
    path = make_weights(tmp_path_factory.mktemp("w") / "nus.safetensors", MICRO_PRESET)
    return Segmenter.from_weights(path, device="cpu")


def _kitti_tree(root, seqs=("08",), frames=3):
    scans = {}
    for seq in seqs:
        folder = root / "sequences" / seq / "velodyne"
        folder.mkdir(parents=True)
        for i in range(frames):
            pts = _scan(N + 10 * i)
            pts.tofile(folder / f"{i:06d}.bin")
            scans[(seq, i)] = pts
    return scans


def test_detect_every_input_kind(tmp_path):
    _kitti_tree(tmp_path / "k")
    assert detect_container(tmp_path / "k") == "scan-files"
    assert detect_container(tmp_path / "k" / "sequences" / "08" / "velodyne" / "000001.bin") == "scan-files"
    assert detect_container(tmp_path / "k" / "sequences" / "*" / "velodyne" / "*.bin") == "scan-files"
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match=r"no metadata\.yaml"):
        detect_container(tmp_path / "empty")


def test_label_kitti_tree_to_semantickitti_layout_and_score_it(tmp_path, kitti_seg, capsys):
    scans = _kitti_tree(tmp_path / "in", seqs=("08", "11"), frames=1)
    out = tmp_path / "sub"
    summary = run_label(
        LabelOptions(input=tmp_path / "in", output=out, format="semantickitti", quiet=True),
        segmenter=kitti_seg,
    )
    assert summary.scans == 2
    allowed = {c["submission_id"] for c in load_json("labelsets/semantickitti19.json")["classes"]} | {0}
    for (seq, i), pts in scans.items():
        f = out / "sequences" / seq / "predictions" / f"{i:06d}.label"
        raw = np.fromfile(f, dtype="<u4")
        assert raw.shape[0] == pts.shape[0]  # one uint32 per point, in point order
        assert set(np.unique(raw).tolist()) <= allowed
        # used as ground truth (instance bits set, as in the real label files) beside velodyne/
        labels = tmp_path / "in" / "sequences" / seq / "labels"
        labels.mkdir()
        (raw | np.uint32(5 << 16)).astype("<u4").tofile(labels / f"{i:06d}.label")
    assert not list(tmp_path.glob(".sub.tmp-*"))
    # evaluate on the scan files: every raw id maps back to the class the network predicted
    weights = tmp_path / "k.safetensors"
    save_weights(kitti_seg.model, weights, kitti_seg.preset)
    glob = str(tmp_path / "in" / "sequences" / "*" / "velodyne" / "*.bin")
    assert main(["evaluate", glob, "-w", str(weights), "--json", "-q"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["oacc"] == pytest.approx(1.0)


def test_semantickitti_layout_refuses_other_weights(tmp_path, nus_seg):
    _kitti_tree(tmp_path / "in", frames=1)
    with pytest.raises(Exception, match="semantickitti weights"):
        run_label(
            LabelOptions(input=tmp_path / "in", output=tmp_path / "o", format="semantickitti", quiet=True),
            segmenter=nus_seg,
        )
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.tmp-*"))


def test_parquet_output_is_a_dataset(tmp_path, nus_seg):
    _kitti_tree(tmp_path / "in", frames=2)
    out = tmp_path / "scans.parquet"
    run_label(LabelOptions(input=tmp_path / "in", output=out, quiet=True), segmenter=nus_seg)
    ds = ScanDataset(out, "val")
    assert len(ds) == 2 and ds.labelset.name == "nuscenes16"
    pts, labels = ds[1]
    assert pts.shape == (N + 10, 4) and labels.shape == (N + 10,)
    assert pq.read_table(out).column("sequence").to_pylist() == ["/sequences/08"] * 2
    # the labeller's Parquet is an input again (scan-schema Parquet) and scores itself perfectly
    assert detect_container(out) == "scan-parquet"
    weights = tmp_path / "w.safetensors"
    save_weights(nus_seg.model, weights, nus_seg.preset)
    assert main(["evaluate", str(out), "-w", str(weights), "--max-scans", "1", "--json", "-q"]) == 0


def test_nuscenes_dataset_to_lidarseg_submission(tmp_path, nus_seg, capsys):
    root, ds = tmp_path / "nuscenes", tmp_path / "ds"
    make_nuscenes(root, {"scene-0061": 2, "scene-0103": 1})
    assert main(["convert", "nuscenes", str(root), "-o", str(ds), "-q"]) == 0
    sd = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    keyframes = {r["token"]: r for r in sd if r["is_key_frame"] and "LIDAR_TOP" in r["filename"]}
    out = tmp_path / "sub"
    summary = run_label(
        LabelOptions(input=ds, output=out, format="nuscenes-lidarseg", quiet=True), segmenter=nus_seg
    )
    assert summary.scans == 3
    bins = sorted((out / "lidarseg").glob("*/*_lidarseg.bin"))
    assert len(bins) == 3
    for b in bins:
        token = b.name[: -len("_lidarseg.bin")]
        assert token in keyframes
        n = np.fromfile(root / keyframes[token]["filename"], dtype="<f4").size // 5
        pred = np.fromfile(b, dtype=np.uint8)
        assert pred.shape[0] == n and pred.min() >= 1 and pred.max() <= 16  # challenge indices 1..16
        meta = json.loads((out / b.parent.name / "submission.json").read_text())["meta"]
        assert meta == {
            "use_camera": False,
            "use_lidar": True,
            "use_radar": False,
            "use_map": False,
            "use_external": False,
        }
    # the dataset's poses reach the Parquet output's pose column
    run_label(LabelOptions(input=ds, output=tmp_path / "p.parquet", quiet=True), segmenter=nus_seg)
    out_ds, in_ds = ScanDataset(tmp_path / "p.parquet", "x"), ScanDataset(ds, "train")
    poses = {out_ds.read_scan(i)["timestamp_ns"]: out_ds.read_scan(i)["pose"] for i in range(len(out_ds))}
    first = in_ds.read_scan(0)
    np.testing.assert_allclose(poses[first["timestamp_ns"]], first["pose"])


def test_lidarseg_layout_needs_a_dataset(tmp_path, nus_seg):
    _kitti_tree(tmp_path / "in", frames=1)
    with pytest.raises(Exception, match="converted nuScenes dataset"):
        run_label(
            LabelOptions(
                input=tmp_path / "in", output=tmp_path / "o", format="nuscenes-lidarseg", quiet=True
            ),
            segmenter=nus_seg,
        )


def test_mcap_output_one_cloud_per_scan(tmp_path, nus_seg):
    from tests.helpers.logs import read_mcap

    _kitti_tree(tmp_path / "in", frames=2)
    run_label(LabelOptions(input=tmp_path / "in", output=tmp_path / "o.mcap", quiet=True), segmenter=nus_seg)
    topics = [m[0] for m in read_mcap(tmp_path / "o.mcap")["messages"]]
    assert topics.count("/sequences/08") == 2 and topics.count("/sequences/08/labelled") == 2


def test_info_on_scan_files_and_dataset(tmp_path):
    _kitti_tree(tmp_path / "in", frames=2)
    info = inspect_log(tmp_path / "in")
    assert info["container"] == "scan-files" and info["topics"][0]["count"] == 2
    with open_source(tmp_path / "in", fields="x,y,z,intensity") as src:
        assert len(list(src.records())) == 2
    w = DatasetWriter(tmp_path / "ds", labelset="semantickitti19", dataset="t")
    with w.sequence("val", "08") as seq:
        seq.add(frame_index=0, timestamp_ns=5, frame_id="velo", points=_scan(), labels=None)
    w.finish()
    info = inspect_log(tmp_path / "ds")
    assert info["container"] == "dataset" and info["topics"][0]["topic"] == "/val/08"


def test_a_scan_file_of_the_wrong_layout_is_refused_before_the_weights_load(tmp_path, capsys):
    bad = tmp_path / "000000.bin"
    bad.write_bytes(np.zeros(5, np.float32).tobytes())  # 5 floats: not a whole x,y,z,intensity point
    out = tmp_path / "o.parquet"
    # the weights file does not exist either: the scan's error must come first
    assert main(["label", str(bad), "-o", str(out), "--weights", str(tmp_path / "none.safetensors")]) == 1
    err = capsys.readouterr().err
    assert "20 bytes is not a whole number of 4-float32 points" in err and "weights" not in err
    assert not out.exists() and bad.read_bytes() == bytes(20)


def test_scan_files_read_again_on_a_second_pass(tmp_path):
    _kitti_tree(tmp_path / "in", frames=2)
    with open_source(tmp_path / "in") as src:
        first = [r.data for r in src.records()]
        again = [r.data for r in src.records()]
    assert len(first) == 2 and first == again and first[0] != first[1]
