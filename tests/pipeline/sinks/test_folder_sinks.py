"""The benchmark folder sink picked by format name, and the pose lookup of the Parquet sink."""

from __future__ import annotations

import numpy as np
import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.sinks.folder_sinks import open_folder_sink, pose_lookup
from pipeline.sinks.nuscenes_sink import NuScenesLidarsegSink
from pipeline.sinks.semantickitti_sink import SemanticKittiSink
from pipeline.sources.scan_meta import ScanMeta
from tests.helpers.scans import labelled_scan


class Source:
    """A dataset-like source: ``scan_meta`` from a dict keyed by (topic, index)."""

    container = "dataset"

    def __init__(self, metas=None):
        self.metas = metas or {}
        self.asked: list[tuple[str, int]] = []

    def scan_meta(self, topic, index):
        self.asked.append((topic, index))
        return self.metas.get((topic, index))


@pytest.mark.parametrize(
    ("fmt", "labelset", "cls"),
    [
        ("semantickitti", "semantickitti19", SemanticKittiSink),
        ("nuscenes-lidarseg", "nuscenes16", NuScenesLidarsegSink),
    ],
)
def test_open_folder_sink_picks_the_sink_and_passes_its_options(tmp_path, fmt, labelset, cls):
    source = Source()
    sink = open_folder_sink(fmt, tmp_path / "out", source=source, labelset=labelset, overwrite=False)
    assert type(sink) is cls and sink.path == tmp_path / "out" and sink.source is source
    sink.abort()
    (tmp_path / "out").mkdir()
    with pytest.raises(OutputExistsError):
        open_folder_sink(fmt, tmp_path / "out", source=source, labelset=labelset, overwrite=False)
    open_folder_sink(fmt, tmp_path / "out", source=source, labelset=labelset, overwrite=True).abort()
    other = "nuscenes16" if labelset == "semantickitti19" else "semantickitti19"
    with pytest.raises(InputError, match=f"predict {other}"):
        open_folder_sink(fmt, tmp_path / "new", source=source, labelset=other, overwrite=False)


POSE = np.arange(16, dtype=np.float64).reshape(4, 4)


def test_the_dataset_pose_comes_first():
    scan = labelled_scan([1], topic="/s", sequence=3)
    source = Source({("/s", 3): ScanMeta("s", "3", pose=POSE)})
    called = []
    pose = pose_lookup(source, lambda *a: called.append(a))(scan)
    assert pose is POSE and called == [] and source.asked == [("/s", 3)]


@pytest.mark.parametrize("meta", [None, ScanMeta("s", "3")])
def test_without_a_dataset_pose_the_tf_tree_is_asked(meta):
    scan = labelled_scan([1], topic="/s", sequence=3, frame_id="velo", stamp_ns=123_456)
    source = Source({} if meta is None else {("/s", 3): meta})
    called = []

    def tf(frame_id, stamp_ns, topic):
        called.append((frame_id, stamp_ns, topic))
        return POSE + 1

    np.testing.assert_array_equal(pose_lookup(source, tf)(scan), POSE + 1)
    assert called == [("velo", 123_456, "/s")]
    assert pose_lookup(source)(scan) is None


def test_a_log_without_tf_has_no_pose():
    scan = labelled_scan([1])
    assert pose_lookup(object())(scan) is None
    np.testing.assert_array_equal(pose_lookup(object(), lambda f, s, t: POSE)(scan), POSE)
