"""SemanticKITTI submission folders: one little-endian uint32 raw id per point, in the benchmark layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.sinks import semantickitti_sink
from pipeline.sinks.semantickitti_sink import SemanticKittiSink, submission_table
from pipeline.sources.scan_meta import ScanMeta
from tests.helpers.scans import labelled_scan

LABELSETS = Path(__file__).resolve().parents[3] / "schemas" / "labelsets"


class MetaSource:
    """A scan-file-like source: ``scan_meta`` from a dict keyed by (topic, index)."""

    def __init__(self, metas: dict[tuple[str, int], ScanMeta] | None = None):
        self.metas = metas or {}

    def scan_meta(self, topic: str, index: int) -> ScanMeta | None:
        return self.metas.get((topic, index))


def _raw_ids(labelset: str) -> dict[int, int]:
    data = json.loads((LABELSETS / f"{labelset}.json").read_text())
    return {c["id"]: c["submission_id"] for c in data["classes"]}


@pytest.mark.parametrize("labelset", ["semantickitti19", "nuscenes16"])
def test_submission_table_maps_every_class_and_the_rest_to_zero(labelset):
    table = submission_table(labelset)
    ids = _raw_ids(labelset)
    assert table.shape == (256,) and table.dtype == np.int64
    expected = np.zeros(256, np.int64)
    for cid, raw in ids.items():
        expected[cid] = raw
    np.testing.assert_array_equal(table, expected)
    assert table[255] == 0


def test_submission_table_refuses_a_labelset_without_submission_ids(monkeypatch):
    classes = [{"id": 0, "name": "a", "submission_id": 7}, {"id": 1, "name": "b"}]
    monkeypatch.setattr(semantickitti_sink, "load_json", lambda rel: {"classes": classes})
    with pytest.raises(InputError, match=r"^label set mine has no submission ids$"):
        submission_table("mine")


def test_the_sink_needs_semantickitti_weights_and_a_scan_source(tmp_path):
    with pytest.raises(InputError, match=r"needs semantickitti weights .*these weights predict nuscenes16"):
        SemanticKittiSink(tmp_path / "out", source=MetaSource(), labelset="nuscenes16")
    with pytest.raises(InputError) as info:
        SemanticKittiSink(tmp_path / "out", source=object(), labelset="semantickitti19")
    assert str(info.value) == "the SemanticKITTI layout is written for scan files or dataset inputs, not logs"
    assert list(tmp_path.iterdir()) == []


def test_label_files_hold_raw_ids_at_the_scans_paths(tmp_path):
    source = MetaSource(
        {
            ("/seq", 0): ScanMeta(sequence="08", stem="000123"),
            ("/seq", 1): ScanMeta(sequence="08", stem="000124"),
        }
    )
    out = tmp_path / "out"
    sink = SemanticKittiSink(str(out), source=source, labelset="semantickitti19")
    assert sink.path == out and sink.messages == 0 and sink.labelled_topics == {}
    first = labelled_scan([0, 1, 255, 18, 0], topic="/seq", sequence=0)
    second = labelled_scan([5, 5, 5], topic="/seq", sequence=1, frame_index=1)
    sink.copy(first.record)  # records are ignored
    sink.add_scan(first)
    sink.add_scan(second)
    assert sink.messages == 2 and not out.exists()
    sink.commit({"preset": "semantickitti"})
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == ["sequences/08/predictions/000123.label", "sequences/08/predictions/000124.label"]
    raw = _raw_ids("semantickitti19")
    got = np.fromfile(out / "sequences/08/predictions/000123.label", dtype="<u4")
    np.testing.assert_array_equal(got, [raw[0], raw[1], 0, raw[18], raw[0]])
    assert (out / "sequences/08/predictions/000123.label").stat().st_size == 5 * 4
    np.testing.assert_array_equal(
        np.fromfile(out / "sequences/08/predictions/000124.label", dtype="<u4"), [raw[5]] * 3
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize(("topic", "sequence"), [("/velodyne/", "velodyne"), ("/Xylo/", "Xylo")])
def test_without_scan_meta_the_topic_and_frame_index_name_the_file(tmp_path, topic, sequence):
    out = tmp_path / "out"
    sink = SemanticKittiSink(out, source=MetaSource(), labelset="semantickitti19")
    sink.add_scan(labelled_scan([1, 2], topic=topic, sequence=3, frame_index=42))
    sink.commit({})
    assert [p.name for p in (out / "sequences").iterdir()] == [sequence]  # only the slashes are stripped
    got = np.fromfile(out / "sequences" / sequence / "predictions" / "000042.label", dtype="<u4")
    raw = _raw_ids("semantickitti19")
    np.testing.assert_array_equal(got, [raw[1], raw[2]])


def test_two_scans_on_one_file_are_refused(tmp_path):
    source = MetaSource({("/a", 0): ScanMeta("00", "000001"), ("/b", 0): ScanMeta("00", "000001")})
    sink = SemanticKittiSink(tmp_path / "out", source=source, labelset="semantickitti19")
    sink.add_scan(labelled_scan([1], topic="/a", sequence=0))
    with pytest.raises(
        InputError, match=r"^two scans map to sequences/00/predictions/000001\.label; label one"
    ):
        sink.add_scan(labelled_scan([2], topic="/b", sequence=0))
    assert sink.messages == 1
    sink.abort()
    assert list(tmp_path.iterdir()) == []


def test_overwrite_replaces_an_existing_submission(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.txt").write_text("x")
    with pytest.raises(OutputExistsError):
        SemanticKittiSink(out, source=MetaSource(), labelset="semantickitti19")
    sink = SemanticKittiSink(out, source=MetaSource(), labelset="semantickitti19", overwrite=True)
    sink.add_scan(labelled_scan([0], topic="/s"))
    sink.commit({})
    assert [str(p.relative_to(out)) for p in sorted(out.rglob("*.label"))] == [
        "sequences/s/predictions/000000.label"
    ]
    assert not (out / "stale.txt").exists()
