"""The offline stage between reader and writer: log order kept, output behind by the window, fusion on."""

from types import SimpleNamespace

import numpy as np
import torch

from pipeline.label.fusion_stage import OfflineStage
from pipeline.label.plan import _Item
from pipeline.records import ChannelInfo, MessageRecord

C = 16
MANMADE, VEG = 14, 15
LIDAR = ChannelInfo(1, "/lidar", "cdr", None)
IMU = ChannelInfo(2, "/imu", "cdr", None)
WALL = np.column_stack(
    [
        np.repeat(np.arange(0, 10, 0.1), 10),
        np.full(1000, 8.0),
        np.tile(np.arange(0, 1, 0.1), 100),
        np.ones(1000),
    ]
).astype(np.float32)


class Writer:
    def __init__(self, stage_scans: list[int]):
        self.items: list[tuple[_Item, object]] = []
        self.scans_in = stage_scans

    def submit(self, job):
        self.items += job


class Views:
    """Stands in for the network: manmade everywhere, vegetation in scan 5 (a wrong label)."""

    def probabilities(self, points):
        k = int(points[0, 3])
        probs = torch.full((len(points), C), 0.4 / (C - 1))
        probs[:, VEG if k == 5 else MANMADE] = 0.6
        return probs, torch.ones(len(points), dtype=torch.bool)


def log(n: int) -> list[_Item]:
    items = []
    for k in range(n):
        stamp = 1_000_000_000 + k * 100_000_000
        pts = WALL.copy()
        pts[:, 3] = k
        rec = MessageRecord(LIDAR, stamp, stamp, k, b"cloud%d" % k)
        items.append(_Item(rec, cloud=SimpleNamespace(frame_id="lidar", stamp_ns=stamp), points=pts))
        items.append(_Item(MessageRecord(IMU, stamp + 1, stamp + 1, k, b"imu%d" % k)))
    return items


def run(neighbours: int, poses, n: int = 12, note=lambda s: None, dataset=None):
    seg = SimpleNamespace(
        preset=SimpleNamespace(labelset="nuscenes16", width=480), device=torch.device("cpu")
    )
    scans_in: list[int] = []
    writer = Writer(scans_in)
    stage = OfflineStage(
        seg, writer, 1, neighbours, poses, False, {"predict": 0.0}, note=note, dataset=dataset
    )
    stage.augmented = Views()
    lag = []
    items = log(n)
    for it in items:
        stage.add(it)
        if it.points is not None:
            scans_in.append(1)
            written = sum(1 for i, _ in writer.items if i.points is not None)
            lag.append(len(scans_in) - written)
    stage.flush()
    return stage, items, writer.items, lag


def test_items_leave_in_log_order_unchanged_behind_by_the_window():
    stage, items, written, lag = run(1, lambda frame, stamp, topic: np.eye(4))
    assert [i for i, _ in written] == items and all(a is b for (a, _), b in zip(written, items, strict=True))
    assert [bytes(i.record.data) for i, _ in written] == [bytes(i.record.data) for i in items]
    assert max(lag) == 5  # the window reaches 0.5 s = 5 scans ahead at 10 Hz
    assert stage.pose_sources == {"/lidar": "tf"}


def test_temporal_fusion_corrects_a_scan_and_plain_does_not():
    _, _, fused, _ = run(1, lambda frame, stamp, topic: np.eye(4))
    _, _, plain, _ = run(0, None)
    labels = {int(i.points[0, 3]): p.labels for i, p in fused if i.points is not None}
    plain_labels = {int(i.points[0, 3]): p.labels for i, p in plain if i.points is not None}
    assert (plain_labels[5] == VEG).all()
    assert (labels[5] == MANMADE).all()


def test_a_broken_tf_chain_mid_log_falls_back_per_scan():
    def poses(frame, stamp, topic):
        return None if stamp == 1_300_000_000 else np.eye(4)

    notes = []
    stage, _, written, _ = run(1, poses, note=notes.append)
    assert stage.topics["/lidar"].fallbacks == 1
    assert notes == [
        "warning: /lidar: 1 scan(s) had no TF pose at their stamp (first at 1300000000 ns); "
        "--temporal labelled them unfused"
    ]
    assert sum(1 for i, _ in written if i.points is not None) == 12


def test_label_stage_is_batches_for_a_plain_job_and_checks_the_counts():
    import pytest

    from harpnext.errors import InputError
    from pipeline.label.batching import Batches
    from pipeline.label.fusion_stage import label_stage, offline_metadata

    seg = SimpleNamespace(
        preset=SimpleNamespace(labelset="nuscenes16", width=480), device=torch.device("cpu")
    )
    opts = SimpleNamespace(uncertainty=False, input="x.mcap", salvage=False)
    args = (opts, seg, Writer([]), 4, {"predict": 0.0}, None, lambda s: None)
    plain = label_stage(*args)
    assert isinstance(plain, Batches) and offline_metadata(plain) == {}
    with pytest.raises(InputError, match="--tta takes 1 to 8"):
        label_stage(*args, views=9)
    with pytest.raises(InputError, match="--temporal takes 1 to 8"):
        label_stage(*args, neighbours=9)
    stage, _, _, _ = run(1, lambda frame, stamp, topic: np.eye(4))
    meta = offline_metadata(stage)
    assert meta["tta_views"] == "1" and meta["temporal_neighbours"] == "1"
    assert meta["pose_source"] == '{"/lidar": "tf"}' and meta["temporal_offsets"] == '{"/lidar": [5]}'


def test_dataset_poses_come_before_tf_and_a_missing_one_falls_back_per_scan():
    """A scan folder's or Parquet's stored poses, looked up by topic and index (the record's sequence)."""
    asked = []

    def dataset(topic, index):
        asked.append((topic, index))
        return None if index == 3 else np.eye(4)

    notes = []
    stage, _, fused, _ = run(1, lambda frame, stamp, topic: None, note=notes.append, dataset=dataset)
    assert stage.pose_sources == {"/lidar": "dataset"} and stage.topics["/lidar"].fallbacks == 1
    assert ("/lidar", 11) in asked
    assert notes == [
        "warning: /lidar: 1 scan(s) had no dataset pose at their stamp (first at 1300000000 ns); "
        "--temporal labelled them unfused"
    ]
    labels = {int(i.points[0, 3]): p.labels for i, p in fused if i.points is not None}
    assert (labels[5] == MANMADE).all()  # fused by the dataset's poses (TF has none here)
