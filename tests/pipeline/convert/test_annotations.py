"""``harpnext convert annotations``: round trips through the real formats (our PCD export, edited and
written back in every PCD encoding; Segments.ai labels as the service hands them out) into a dataset
read by the trainer's reader, each failing if a label is dropped or moved; bad returns refused with
the file named; a second run adds and never duplicates."""

from __future__ import annotations

import base64
import gzip
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from harpnext.data import ScanDataset
from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from pipeline.convert.annotations import convert_annotations, sequence_name
from pipeline.review.annotator_export import export_scans
from pipeline.review.labelled_log import iter_frames, open_labelled
from tests.helpers.scene import label_scene, write_scene_log

NUSC = get_labelset("nuscenes16")
ENCODINGS = ("ascii", "binary", "binary_compressed")


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("scene")
    return label_scene(write_scene_log(d / "scene.mcap", scans=3), d / "drive.mcap")


@pytest.fixture(scope="module")
def frames(labelled: Path) -> dict[int, object]:
    return {f.log_time_ns: f for f in iter_frames(open_labelled(labelled), truth=False)}


def corrections(n: int, seed: int) -> np.ndarray:
    """An annotator's labels: every class, some points left unlabelled (255)."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, NUSC.num_classes, n).astype(np.uint8)
    labels[rng.permutation(n)[: n // 10]] = 255
    return labels


def read_pcd(path: Path):
    from pypcd4 import PointCloud

    return PointCloud.from_path(path).pc_data


def save_pcd(path: Path, data: np.ndarray, encoding: str) -> None:
    """Write ``data`` (structured) as an annotation tool would, in ``encoding``."""
    from pypcd4 import Encoding, PointCloud

    names = data.dtype.names
    cloud = PointCloud.from_points([data[n] for n in names], names, [data.dtype[n] for n in names])
    cloud.save(path, encoding=Encoding(encoding))


def edit_pcds(folder: Path, seed: int = 0) -> dict[str, np.ndarray]:
    """Relabel every exported PCD under ``folder`` (one encoding each, in turn); the new labels by name."""
    out = {}
    for k, path in enumerate(sorted(folder.glob("*.pcd"))):
        data = read_pcd(path).copy()
        data["label"] = corrections(len(data), seed + k)
        save_pcd(path, data, ENCODINGS[k % 3])
        out[path.stem] = data["label"].astype(np.uint8)
    return out


def dataset_scans(root: Path, split: str = "train") -> dict[int, dict]:
    ds = ScanDataset(root, split)
    return {s["log_time_ns"]: s for s in (ds.read_scan(i) for i in range(len(ds)))}


def check_dataset(root: Path, frames: dict, want: dict[str, np.ndarray]) -> None:
    """Every corrected scan in the dataset, every point in export order with its new label."""
    got = dataset_scans(root)
    assert len(got) == len(want)
    for name, labels in want.items():
        t = int(name.rsplit("__", 1)[1])
        scan, frame = got[t], frames[t]
        np.testing.assert_array_equal(scan["label"], labels)  # no label dropped or moved
        np.testing.assert_array_equal(scan["points"][:, :3], frame.xyz)
        np.testing.assert_allclose(scan["points"][:, 3], frame.intensity)  # the rule's scale is 1 here
        assert scan["topic"] == "/lidar/points" and scan["dataset"] == "drive"
        assert scan["timestamp_ns"] == frame.stamp_ns
    ds = ScanDataset(root, "train")
    points, labels = ds[0]  # the trainer's reader: 255 stays ignore
    assert (labels == 255).any() and labels.max() == 255 and len(points) == len(labels)


def test_pcd_round_trip_in_every_encoding(labelled, frames, tmp_path):
    out = tmp_path / "returned"
    export_scans(labelled, out, fmt="pcd")
    index = json.loads((out / "review.json").read_text())
    assert index["labelset"] == "nuscenes16" and all("check" in s for s in index["scans"])
    want = edit_pcds(out)
    summary = convert_annotations(out, tmp_path / "ds")
    assert summary.added == 3 and summary.replaced == 0 and not summary.skipped
    check_dataset(tmp_path / "ds", frames, want)
    assert summary.manifest["splits"]["train"]["files"][0]["sequence"] == sequence_name(
        "drive", "/lidar/points"
    )


def _release(samples: list[dict], categories: list[dict]) -> dict:
    """A Segments.ai release file as the service hands it out (the fields we read, and some others)."""
    return {
        "name": "v0.1",
        "dataset": {
            "owner": "team",
            "name": "drive",
            "task_type": "pointcloud-segmentation",
            "labelsets": [{"name": "ground-truth"}],
            "task_attributes": {"format_version": "0.1", "categories": categories},
            "samples": samples,
        },
    }


def _objects(labels: np.ndarray, category_of: dict[int, int]) -> tuple[np.ndarray, list[dict]]:
    """Instance ids as an annotator makes them: two objects per class, ids unrelated to the classes."""
    ids = np.zeros(len(labels), np.int64)
    annotations = []
    next_id = 7
    for c in np.unique(labels[labels != 255]):
        where = np.flatnonzero(labels == c)
        for half in (where[::2], where[1::2]):
            ids[half] = next_id
            annotations.append({"id": next_id, "category_id": category_of[int(c)]})
            next_id += 3
    return ids, annotations


def test_segments_ai_round_trip_through_instances_and_categories(labelled, frames, tmp_path):
    out = tmp_path / "returned"
    export_scans(labelled, out, fmt="segments")
    cats = json.loads((out / "segments_categories.json").read_text())["categories"]
    category_of = {i: c["id"] for i, c in enumerate(cats)}
    names = sorted(p.stem for p in out.glob("*.pcd"))
    want = {n: corrections(len(read_pcd(out / f"{n}.pcd")), 10 + k) for k, n in enumerate(names)}
    samples = []
    for k, name in enumerate(names[:2]):
        ids, annotations = _objects(want[name], category_of)
        point_annotations: object = ids.tolist()
        if k == 1:  # the SDK's compressed form
            data = gzip.compress(ids.astype("<u1").tobytes())
            point_annotations = {"encoding": "gzip-uint8-base64", "data": base64.b64encode(data).decode()}
        attrs = {"format_version": "0.1", "annotations": annotations, "point_annotations": point_annotations}
        label = {"label_status": "REVIEWED", "attributes": attrs}
        samples.append({"uuid": str(k), "name": f"{name}.pcd", "labels": {"ground-truth": label}})
    samples.append({"uuid": "x", "name": "other.pcd", "labels": {"ground-truth": None}})
    (out / "release.json").write_text(json.dumps(_release(samples, cats)))
    # the third scan: its exported label file edited in place
    ids, annotations = _objects(want[names[2]], category_of)
    label_file = out / f"{names[2]}.segments.json"
    label_file.write_text(
        json.dumps({"format_version": "0.1", "annotations": annotations, "point_annotations": ids.tolist()})
    )
    summary = convert_annotations(out, tmp_path / "ds")
    assert summary.added == 3
    check_dataset(tmp_path / "ds", frames, want)


def test_rerun_adds_and_never_duplicates_and_the_newer_file_wins(labelled, frames, tmp_path):
    first, second = tmp_path / "drop1", tmp_path / "drop2"
    export_scans(labelled, first, fmt="pcd", review=2)
    want = edit_pcds(first)
    ds = tmp_path / "ds"
    assert convert_annotations(first, ds).added == 2
    again = convert_annotations(first, ds)
    assert (again.added, again.replaced, again.unchanged) == (0, 0, 2)
    export_scans(labelled, second, fmt="pcd")  # every scan: one new, two annotated again
    newer = edit_pcds(second, seed=50)
    later = max(p.stat().st_mtime_ns for p in first.glob("*.pcd")) + 10**9
    for p in second.glob("*.pcd"):
        os.utime(p, ns=(later, later))
    summary = convert_annotations(tmp_path, ds)  # both drops at once: the newer copy of each scan
    assert summary.added == 1 and summary.replaced == 2
    assert any("annotated more than once" in n for n in summary.notes)
    assert set(dataset_scans(ds)) == set(frames)
    check_dataset(ds, frames, newer)
    del want


def _fresh_export(labelled: Path, folder: Path) -> list[Path]:
    export_scans(labelled, folder, fmt="pcd")
    edit_pcds(folder)
    return sorted(folder.glob("*.pcd"))


def _refused(folder: Path, out: Path, *texts: str) -> str:
    with pytest.raises(InputError) as err:
        convert_annotations(folder, out)
    message = str(err.value)
    for text in texts:
        assert text in message
    assert not (out / "manifest.json").exists()
    return message


@pytest.mark.parametrize("damage", ["reorder", "drop", "class", "truncate", "identity"])
def test_bad_returns_are_refused_naming_the_file(labelled, tmp_path, damage):
    folder = tmp_path / "returned"
    pcds = _fresh_export(labelled, folder)
    bad = pcds[1]
    data = read_pcd(bad).copy()
    if damage == "reorder":
        save_pcd(bad, data[::-1].copy(), "binary")
        _refused(folder, tmp_path / "ds", str(bad), "point order changed")
    elif damage == "drop":
        save_pcd(bad, data[:-1].copy(), "ascii")
        _refused(folder, tmp_path / "ds", str(bad), "point count changed")
    elif damage == "class":
        data["label"][3] = 20
        save_pcd(bad, data, "binary_compressed")
        _refused(folder, tmp_path / "ds", str(bad), "outside the class set", "20")
    elif damage == "truncate":
        bad.write_bytes(bad.read_bytes()[:-300])
        _refused(folder, tmp_path / "ds", str(bad), "truncated")
    else:
        stranger = folder / "someone_else.pcd"
        shutil.copy(bad, stranger)
        _refused(folder, tmp_path / "ds", str(stranger), "not one of our exports")


def test_skip_bad_converts_the_rest(labelled, tmp_path):
    folder = tmp_path / "returned"
    pcds = _fresh_export(labelled, folder)
    pcds[0].write_bytes(pcds[0].read_bytes()[:-100])
    summary = convert_annotations(folder, tmp_path / "ds", skip_bad=True)
    assert summary.added == 2 and len(summary.skipped) == 1 and str(pcds[0]) in summary.skipped[0]


def test_segments_categories_outside_the_class_set_and_stray_objects(labelled, tmp_path):
    out = tmp_path / "returned"
    export_scans(labelled, out, fmt="segments", review=1)
    name = next(out.glob("*.pcd")).stem
    n = len(read_pcd(out / f"{name}.pcd"))
    label = out / f"{name}.segments.json"
    label.write_text(
        json.dumps({"annotations": [{"id": 1, "category_id": 99}], "point_annotations": [1] * n})
    )
    _refused(out, tmp_path / "ds", str(label), "category ids outside the class set", "99")
    label.write_text(json.dumps({"annotations": [], "point_annotations": [4] * n}))
    _refused(out, tmp_path / "ds2", str(label), "objects without an annotation")
    label.write_text(json.dumps({"annotations": [], "point_annotations": [0] * (n - 1)}))
    _refused(out, tmp_path / "ds3", str(label), f"{n - 1} point annotations")
    label.write_text('{"annotations": [], "point_annotations": [0, 0')
    _refused(out, tmp_path / "ds4", str(label), "truncated")


def test_cli_converts_and_says_what_it_did(labelled, tmp_path, capsys):
    from pipeline.cli import main

    folder = tmp_path / "returned"
    _fresh_export(labelled, folder)
    out = tmp_path / "ds"
    assert main(["convert", "annotations", str(folder), "-o", str(out)]) == 0
    assert "3 scans added" in capsys.readouterr().out
    assert main(["convert", "annotations", str(folder), "-o", str(out)]) == 0
    assert "0 scans added, 0 replaced by newer files, 3 already there" in capsys.readouterr().out
    next(folder.glob("*.pcd")).write_bytes(b"# .PCD v0.7\nVERSION 0.7\n")
    assert main(["convert", "annotations", str(folder), "-o", str(tmp_path / "ds2")]) == 1
    assert "not a readable PCD file" in capsys.readouterr().err
    assert main(["convert", "annotations", str(folder), "-o", str(folder / "inside")]) == 1


def test_round_trip_from_a_parquet_labelled_output(tmp_path):
    labelled = label_scene(write_scene_log(tmp_path / "scene.mcap", scans=2), tmp_path / "drive.parquet")
    frames = {f.log_time_ns: f for f in iter_frames(open_labelled(labelled), truth=False)}
    out = tmp_path / "returned"
    export_scans(labelled, out, fmt="pcd")
    want = edit_pcds(out)
    convert_annotations(out, tmp_path / "ds")
    got = dataset_scans(tmp_path / "ds")
    for name, labels in want.items():
        scan = got[int(name.rsplit("__", 1)[1])]
        np.testing.assert_array_equal(scan["label"], labels)
        np.testing.assert_array_equal(scan["points"][:, :3], frames[scan["log_time_ns"]].xyz)
        assert scan["frame_id"] == frames[scan["log_time_ns"]].frame_id != ""
