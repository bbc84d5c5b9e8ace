"""nuScenes lidarseg submission folders: a uint8 challenge class per point, per lidar token, per split."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.sinks.nuscenes_sink import SUBMISSION_META, NuScenesLidarsegSink
from pipeline.sources.scan_meta import ScanMeta
from tests.helpers.scans import labelled_scan


class DatasetLike:
    """A converted-dataset-like source: ``container`` and ``scan_meta`` from a dict."""

    container = "dataset"

    def __init__(self, metas: dict[tuple[str, int], ScanMeta] | None = None):
        self.metas = metas or {}

    def scan_meta(self, topic: str, index: int) -> ScanMeta | None:
        return self.metas.get((topic, index))


class LogLike(DatasetLike):
    container = "mcap"


def _sink(path, source, **kw):
    return NuScenesLidarsegSink(path, source=source, labelset="nuscenes16", **kw)


def test_the_sink_needs_nuscenes_weights_and_a_converted_dataset(tmp_path):
    with pytest.raises(InputError, match="needs nuscenes weights; these predict semantickitti19"):
        NuScenesLidarsegSink(tmp_path / "o", source=DatasetLike(), labelset="semantickitti19")
    for source in (LogLike(), object()):
        with pytest.raises(InputError) as info:
            _sink(tmp_path / "o", source)
        assert str(info.value) == (
            "the nuScenes lidarseg layout needs a converted nuScenes dataset as input "
            "(harpnext convert nuscenes ... -o DS), which carries each scan's lidar token"
        )
    assert list(tmp_path.iterdir()) == []


def test_bins_hold_challenge_classes_and_each_split_has_its_submission_json(tmp_path):
    source = DatasetLike(
        {
            ("/train/s", 0): ScanMeta("s", "000000", split="train", token="tokA"),
            ("/val/s", 0): ScanMeta("s", "000000", split="val", token="tokB"),
            ("/x", 0): ScanMeta("x", "000000", token="tokC"),  # no split: "test"
        }
    )
    out = tmp_path / "out"
    sink = _sink(str(out), source)
    assert sink.path == out and sink.messages == 0 and sink.labelled_topics == {}
    a = labelled_scan([0, 3, 15, 7], topic="/train/s")
    sink.copy(a.record)  # ignored
    sink.add_scan(a)
    sink.add_scan(labelled_scan([9], topic="/val/s"))
    sink.add_scan(labelled_scan([2, 2], topic="/x"))
    assert sink.messages == 3 and not out.exists()
    sink.commit({"preset": "nuscenes"})
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == [
        "lidarseg/test/tokC_lidarseg.bin",
        "lidarseg/train/tokA_lidarseg.bin",
        "lidarseg/val/tokB_lidarseg.bin",
        "test/submission.json",
        "train/submission.json",
        "val/submission.json",
    ]
    got = np.fromfile(out / "lidarseg/train/tokA_lidarseg.bin", dtype=np.uint8)
    np.testing.assert_array_equal(got, [1, 4, 16, 8])  # our id + 1
    np.testing.assert_array_equal(np.fromfile(out / "lidarseg/val/tokB_lidarseg.bin", np.uint8), [10])
    np.testing.assert_array_equal(np.fromfile(out / "lidarseg/test/tokC_lidarseg.bin", np.uint8), [3, 3])
    text = (out / "train" / "submission.json").read_text()
    assert text == json.dumps({"meta": SUBMISSION_META}, indent=2) + "\n"
    assert json.loads(text) == {
        "meta": {
            "use_camera": False,
            "use_lidar": True,
            "use_radar": False,
            "use_map": False,
            "use_external": False,
        }
    }
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_left_out_points_get_the_most_frequent_predicted_class(tmp_path):
    source = DatasetLike(
        {
            ("/s", 0): ScanMeta("s", "0", split="v", token="a"),
            ("/s", 1): ScanMeta("s", "1", split="v", token="b"),
        }
    )
    out = tmp_path / "out"
    sink = _sink(out, source)
    sink.add_scan(labelled_scan([255, 4, 6, 6, 255, 4, 6], topic="/s", sequence=0))
    sink.add_scan(labelled_scan([255, 255, 255], topic="/s", sequence=1))  # nothing kept: class 0
    sink.commit({})
    np.testing.assert_array_equal(
        np.fromfile(out / "lidarseg/v/a_lidarseg.bin", np.uint8), [7, 5, 7, 7, 7, 5, 7]
    )
    np.testing.assert_array_equal(np.fromfile(out / "lidarseg/v/b_lidarseg.bin", np.uint8), [1, 1, 1])


@pytest.mark.parametrize(
    "meta", [None, ScanMeta("s", "000000", split="v", token=None), ScanMeta("s", "0", token="")]
)
def test_a_scan_without_a_lidar_token_is_refused(tmp_path, meta):
    source = DatasetLike({} if meta is None else {("/s", 2): meta})
    sink = _sink(tmp_path / "out", source)
    with pytest.raises(InputError, match=r"^scan 5 of /s has no lidar token; reconvert the dataset"):
        sink.add_scan(labelled_scan([1], topic="/s", sequence=2, frame_index=5))
    assert sink.messages == 0
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_abort_leaves_nothing_and_overwrite_replaces(tmp_path):
    source = DatasetLike({("/s", 0): ScanMeta("s", "0", split="v", token="a")})
    out = tmp_path / "out"
    out.mkdir()
    (out / "old").write_text("x")
    with pytest.raises(OutputExistsError):
        _sink(out, source)
    sink = _sink(out, source, overwrite=True)
    sink.add_scan(labelled_scan([1], topic="/s"))
    sink.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and (out / "old").exists()
    sink = _sink(out, source, overwrite=True)
    sink.add_scan(labelled_scan([1], topic="/s"))
    sink.commit({})
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == [
        "lidarseg/v/a_lidarseg.bin",
        "v/submission.json",
    ]
