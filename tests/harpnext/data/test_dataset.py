"""The dataset on disk: DatasetWriter -> Parquet + manifest -> ScanDataset, read back with pyarrow."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pyarrow.parquet as pq
import pytest

from harpnext.data import DatasetWriter, ScanDataset, read_manifest
from harpnext.data.scan_schema import scan_schema
from harpnext.errors import InputError


def _scan(rng: np.random.Generator, n: int, num_classes: int = 16):
    pts = rng.normal(scale=10.0, size=(n, 4)).astype(np.float32)
    lab = rng.integers(0, num_classes, n).astype(np.uint8)
    lab[: n // 10] = 255
    return pts, lab


def _pose(k: int) -> np.ndarray:
    p = np.eye(4)
    p[:3, 3] = [k, 2 * k, 0.5]
    p[0, 1], p[1, 0] = 0.1 * k, -0.1 * k
    return p


@pytest.fixture()
def dataset(tmp_path):
    """Two train sequences and one val sequence with known content."""
    rng = np.random.default_rng(7)
    w = DatasetWriter(tmp_path / "ds", labelset="nuscenes16", dataset="synth")
    truth = {"train": [], "val": []}
    for split, seq_name, sizes in [
        ("train", "a", [50, 70, 30]),
        ("train", "b", [40]),
        ("val", "c", [60, 20]),
    ]:
        with w.sequence(split=split, sequence=seq_name) as seq:
            for k, n in enumerate(sizes):
                pts, lab = _scan(rng, n)
                ring = rng.integers(0, 32, n).astype(np.uint16)
                tm = rng.random(n).astype(np.float32)
                seq.add(
                    frame_index=k,
                    timestamp_ns=1_000 + k,
                    frame_id="lidar",
                    points=pts,
                    labels=lab,
                    ring=ring,
                    time=tm,
                    pose=_pose(k),
                )
                truth[split].append(
                    {
                        "points": pts,
                        "labels": lab,
                        "ring": ring,
                        "time": tm,
                        "pose": _pose(k),
                        "sequence": seq_name,
                        "frame_index": k,
                    }
                )
    manifest = w.finish(extra={"note": "test"})
    return tmp_path / "ds", truth, manifest


def test_round_trip_points_labels_and_columns(dataset):
    root, truth, _ = dataset
    for split in ("train", "val"):
        ds = ScanDataset(root, split=split)
        assert len(ds) == len(truth[split])
        for i, t in enumerate(truth[split]):
            points, labels = ds[i]
            assert points.dtype == np.float32 and points.shape == (len(t["labels"]), 4)
            assert labels.dtype == np.uint8
            np.testing.assert_array_equal(points, t["points"])
            np.testing.assert_array_equal(labels, t["labels"])
            scan = ds.read_scan(i)
            np.testing.assert_array_equal(scan["ring"], t["ring"])
            np.testing.assert_array_equal(scan["time"], t["time"])
            np.testing.assert_array_equal(scan["pose"], t["pose"])
            np.testing.assert_array_equal(scan["points"], t["points"])
            assert scan["sequence"] == t["sequence"] and scan["frame_index"] == t["frame_index"]
            assert scan["dataset"] == "synth" and scan["frame_id"] == "lidar" and scan["score"] is None
        np.testing.assert_array_equal(ds[-1][1], truth[split][-1]["labels"])
        with pytest.raises(IndexError):
            ds[len(ds)]


def test_manifest_counts_files_and_histogram(dataset, tmp_path):
    root, truth, manifest = dataset
    on_disk = json.loads((root / "manifest.json").read_text())
    assert on_disk == manifest == read_manifest(root)
    assert manifest["labelset"] == "nuscenes16" and len(manifest["class_names"]) == 16
    assert manifest["schema_version"] == 1 and manifest["extra"] == {"note": "test"}
    assert manifest["splits"]["train"]["scans"] == 4 and manifest["splits"]["val"]["scans"] == 2
    assert [f["path"] for f in manifest["splits"]["train"]["files"]] == [
        "train/a.parquet",
        "train/b.parquet",
    ]
    assert [f["scans"] for f in manifest["splits"]["train"]["files"]] == [3, 1]
    all_labels = np.concatenate([t["labels"] for s in truth.values() for t in s])
    counts = np.bincount(all_labels, minlength=256)
    assert list(manifest["histogram"].values()) == [int(v) for v in counts[:16]]
    assert manifest["ignored"] == counts[255]
    assert manifest["points"] == all_labels.size
    # one row group per scan, and the shared scan schema with the label set in its metadata
    pf = pq.ParquetFile(root / "train" / "a.parquet")
    assert pf.metadata.num_row_groups == 3
    assert all(pf.metadata.row_group(g).num_rows == 1 for g in range(3))
    assert pf.schema_arrow.remove_metadata().equals(scan_schema(labelset="nuscenes16").remove_metadata())
    assert pf.schema_arrow.metadata[b"harpnext.labelset"] == b"nuscenes16"


def test_reads_one_row_group_and_opens_files_lazily(dataset, monkeypatch):
    root, truth, _ = dataset
    ds = ScanDataset(root, split="train")
    # File b is destroyed after indexing: scans of file a must still read (b is never opened).
    (root / "train" / "b.parquet").write_bytes(b"garbage")
    calls = []
    original = pq.ParquetFile.read_row_group

    def spy(self, i, *args, **kwargs):
        calls.append(i)
        return original(self, i, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "read_row_group", spy)
    monkeypatch.setattr(pq.ParquetFile, "read", lambda *a, **k: pytest.fail("whole-file read"))
    np.testing.assert_array_equal(ds[1][1], truth["train"][1]["labels"])
    assert calls == [1]
    assert ds.locate(3) == ("train/b.parquet", 0, 0)
    with pytest.raises(InputError):
        ds[3]


def _collate(batch):
    return batch


def test_pickles_and_works_with_dataloader_workers(dataset):
    torch = pytest.importorskip("torch")
    root, truth, _ = dataset
    ds = ScanDataset(root, split="train")
    ds[0]  # open a handle in this process; it must not travel
    clone = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(clone[2][0], truth["train"][2]["points"])
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2, collate_fn=_collate)
    got = [labels for batch in loader for _, labels in batch]
    assert len(got) == 4
    for labels, t in zip(got, truth["train"], strict=False):
        np.testing.assert_array_equal(labels, t["labels"])


def test_failed_sequence_leaves_nothing_and_resume(tmp_path):
    rng = np.random.default_rng(0)
    w = DatasetWriter(tmp_path, labelset="semantickitti19", dataset="x")
    with pytest.raises(RuntimeError), w.sequence(split="train", sequence="00") as seq:
        seq.add(frame_index=0, timestamp_ns=0, frame_id="velodyne", points=_scan(rng, 10, 19)[0])
        raise RuntimeError("crash")
    assert not w.has_sequence("train", "00")
    assert list((tmp_path / "train").iterdir()) == []  # no temp left behind
    with w.sequence(split="train", sequence="00") as seq:
        seq.add(frame_index=0, timestamp_ns=0, frame_id="velodyne", points=_scan(rng, 10, 19)[0])
    assert w.has_sequence("train", "00")
    # another writer (another process, a later run) adds a sequence; finish sees both
    w2 = DatasetWriter(tmp_path, labelset="semantickitti19", dataset="x")
    assert w2.has_sequence("train", "00")
    with w2.sequence(split="test", sequence="11") as seq:
        seq.add(frame_index=0, timestamp_ns=5, frame_id="velodyne", points=_scan(rng, 8, 19)[0])
    m = w2.finish()
    assert m["splits"]["train"]["scans"] == 1 and m["splits"]["test"]["scans"] == 1
    assert m["splits"]["test"]["labelled_scans"] == 0
    ds = ScanDataset(tmp_path, split="test")
    points, labels = ds[0]
    assert points.shape == (8, 4) and (labels == 255).all()  # unlabelled -> ignore
    assert ds.read_scan(0)["label"] is None and ds.read_scan(0)["pose"] is None
    with pytest.raises(InputError, match="semantickitti19"):
        DatasetWriter(tmp_path, labelset="nuscenes16", dataset="x")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"points": np.zeros((5, 3), np.float32)}, "shape"),
        ({"points": np.zeros((0, 4), np.float32)}, "empty"),
        ({"points": np.full((5, 4), np.nan, np.float32)}, "NaN"),
        ({"points": np.ones((5, 4), np.float32), "labels": np.zeros(4, np.uint8)}, "labels"),
        ({"points": np.ones((5, 4), np.float32), "labels": np.full(5, 16, np.uint8)}, "outside"),
        ({"points": np.ones((5, 4), np.float32), "labels": np.full(5, -1)}, "class ids"),
        ({"points": np.ones((5, 4), np.float32), "ring": np.zeros(6)}, "ring"),
        ({"points": np.ones((5, 4), np.float32), "pose": np.eye(3)}, "pose"),
    ],
)
def test_add_rejects_bad_scans(tmp_path, kwargs, match):
    w = DatasetWriter(tmp_path, labelset="nuscenes16", dataset="x")
    with pytest.raises(InputError, match=match), w.sequence(split="train", sequence="s") as seq:
        seq.add(frame_index=0, timestamp_ns=0, frame_id="f", **kwargs)
    assert not w.has_sequence("train", "s")


def test_reader_errors(tmp_path, dataset):
    with pytest.raises(InputError, match="manifest"):
        ScanDataset(tmp_path / "nowhere")
    root, _, _ = dataset
    with pytest.raises(InputError, match="no split 'test'"):
        ScanDataset(root, split="test")
    with pytest.raises(InputError, match="invalid sequence"):
        DatasetWriter(tmp_path / "w", labelset="nuscenes16", dataset="x").has_sequence("train", "../evil")
    with pytest.raises(InputError, match="unknown label set"):
        DatasetWriter(tmp_path / "w", labelset="nope", dataset="x")
