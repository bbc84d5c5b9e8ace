"""``pipeline.label`` piece by piece: the option checks, the topic plan, batching, sinks, metadata.

The network is a very small random HARP-NeXt (8 x 32 range image, 8 channels) loaded once and
passed to ``run_label`` as its ``segmenter``, so a whole job costs a fraction of a second. These
tests check the job's wiring and its exact texts and records, never label quality.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

import pipeline.sinks.mcap_sink as mcap_sink_module
from harpnext import Segmenter, __version__
from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError, WeightsError
from harpnext.presets import SEMANTICKITTI
from pipeline.errors import LogError
from pipeline.label import LabelOptions, LabelSummary, TopicPlan, resolve_weights, run_label
from pipeline.label.plan import _auto_range
from pipeline.label.progress import _Progress
from pipeline.label.reading import _END, _decode_loop, _put
from pipeline.label.uncertainty import uncertainty_json
from pipeline.label.writing import _Writer
from pipeline.packets.assembler import ScanAssembler
from pipeline.pointcloud import Cloud, PointField
from pipeline.records import ChannelInfo
from pipeline.sources import MessageRecord, open_source
from pipeline.sources.damage import Damage, damage_json
from tests.helpers.logs import (
    Layout,
    make_cloud,
    read_mcap,
    read_mcap_layout,
    write_ros2_mcap,
)
from tests.helpers.training import MICRO_PRESET, MICRO_SIZES

MICRO_NUSCENES = MICRO_PRESET  # still named "nuscenes" (nuscenes16)
MICRO_KITTI = dataclasses.replace(SEMANTICKITTI, **MICRO_SIZES)  # still named "semantickitti"
SHA = "c0ffee" * 10 + "abcd"
GT = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("label", "u1", 12, 1)], 16)
I_FIELD = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("i", "f4", 12, 1)], 16)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def seg() -> Segmenter:
    torch.manual_seed(0)
    return Segmenter(MICRO_NUSCENES, device="cpu", weights_sha256=SHA)


@pytest.fixture(scope="module")
def kitti_seg() -> Segmenter:
    torch.manual_seed(1)
    return Segmenter(MICRO_KITTI, device="cpu")


class PredictSpy:
    """Wraps a real Segmenter's ``predict`` and records each batch's scan count and keyword args."""

    def __init__(self, seg: Segmenter, monkeypatch):
        self.calls: list[tuple[int, dict]] = []
        real = seg.predict

        def predict(scans, **kw):
            self.calls.append((len(scans), kw))
            return real(scans, **kw)

        monkeypatch.setattr(seg, "predict", predict)

    @property
    def sizes(self) -> list[int]:
        return [n for n, _ in self.calls]


def _opts(inp: Path, out: Path, **kw) -> LabelOptions:
    kw.setdefault("quiet", True)
    kw.setdefault("batch_size", 2)
    return LabelOptions(inp, out, **kw)


def _log(path: Path, n: int = 3, points: int = 40, chatter: int = 1, **kw) -> dict:
    clouds = {"/points": [make_cloud("plain", points, seed=i) for i in range(n)]}
    return write_ros2_mcap(path, clouds, chatter=chatter, **kw)


def _records(path: Path) -> list[MessageRecord]:
    with open_source(path) as src:
        return [r for r in src.records() if isinstance(r, MessageRecord)]


def _plan(topics=(), scale=None, intensity_max=255.0, preset=None):
    notes: list[str] = []
    return TopicPlan(tuple(topics), intensity_max, scale, "/labelled", notes.append, preset=preset), notes


def _cloud(values, dtype) -> Cloud:
    """A decoded one-row cloud whose only field ``v`` holds ``values``."""
    dt = np.dtype(dtype)
    grid = np.zeros((1, len(values)), dtype=np.dtype([("v", dt)]))
    grid["v"][0] = values
    return Cloud(
        grid,
        (PointField("v", 0, dt),),
        "lidar",
        0,
        dt.itemsize,
        dt.itemsize * len(values),
        False,
        memoryview(grid.tobytes()),
    )


# ------------------------------------------------------------------------------------- LabelSummary
def test_summary_rate_shares_and_text():
    s = LabelSummary(
        output=Path("o.mcap"), scans=3, points=1234, wall_s=2.0, class_names=("car", "road", "sky")
    )
    s.topics = {"/a": 2, "/b": 1}
    s.class_counts[0], s.class_counts[1], s.class_counts[255] = 1, 2, 1
    assert s.scans_per_s == 1.5
    assert s.class_shares() == {"car": 0.25, "road": 0.5, "sky": 0.0, "ignored": 0.25}
    assert s.format() == "\n".join(
        [
            "labelled 3 scans (1,234 points) on 2 topic(s) in 2.00 s (1.50 scans/s) -> o.mcap",
            "  /a: 2 scans",
            "  /b: 1 scans",
            "  classes: road 50.0%, car 25.0%, ignored 25.0%",
        ]
    )
    one = LabelSummary(output=Path("o.mcap"), class_names=("car",))
    one.class_counts[0] = 1
    assert one.class_shares() == {"car": 1.0, "ignored": 0.0}
    empty = LabelSummary(output=Path("e.parquet"))
    assert empty.scans_per_s == 0.0 and empty.class_shares() == {"ignored": 0.0}
    assert empty.format().splitlines()[-1] == "  classes: "


def test_summary_text_lists_bad_messages_up_to_twenty():
    s = LabelSummary(output=Path("o.mcap"))
    s.bad_messages = [("/p", t, "too short") for t in range(20)]
    lines = s.format().splitlines()
    assert lines[2] == "  skipped 20 undecodable message(s), copied through unlabelled:"
    assert lines[3] == "    /p at log time 0: too short" and lines[-1] == "    /p at log time 19: too short"
    s.bad_messages.append(("/q", 99, "odd"))
    lines = s.format().splitlines()
    assert lines[2] == "  skipped 21 undecodable message(s), copied through unlabelled:"
    assert "/q" not in "".join(lines[:-1])
    assert lines[-1] == "    ... and 1 more (all in the harpnext metadata)"


def test_summary_text_reports_damage_or_the_salvage_point_in_one_line():
    s = LabelSummary(output=Path("o.mcap"), scans=4, salvaged_at="byte 10", salvage_reason="truncated")
    assert s.format().splitlines()[-1] == (
        "  salvaged: 4 scans labelled; scans lost: those from byte 10 on; why: truncated"
    )
    s.damage = [Damage(10, 30, "bad chunk", 2), Damage(50, 55, "bad record", 1)]
    lines = s.format().splitlines()
    assert lines[-1] == (
        "  salvaged: 4 scans labelled; scans lost: not known (25 bytes and 3 messages of any topic "
        "skipped); why: 2 damaged region(s): bytes 10-30: bad chunk; bytes 50-55: bad record"
    )
    assert lines[-2].startswith("  classes:")  # one line for the salvage, nothing said against it
    s.damage = [Damage(0, 4, "x", None)]
    assert "4 bytes and an unknown number of messages of any topic skipped" in s.format()
    assert LabelSummary(output=Path("o.mcap")).salvage_line() is None


# --------------------------------------------------------------------------------- the intensity rule
@pytest.mark.parametrize(
    ("values", "dtype", "expected"),
    [
        ([0, 1, 1], "u1", 255.0),  # one-byte integers are 0..255 whatever they hold
        ([0, 1, 1], "i1", 255.0),
        ([0, 1, 1], "<u2", 1.0),  # wider integers: by their values
        ([0, 2, 1], "<u2", 255.0),
        ([0.0, 0.5, 1.0], "<f4", 1.0),  # both ends included
        ([0.0, np.nan, np.inf, 0.2], "<f4", 1.0),  # non-finite values do not count
        ([0.0, 1.01], "<f4", 1.0),  # a float within 0..2: a reflectance, over 1 on retro-reflectors
        ([0.0, 2.5], "<f4", 255.0),
        ([-0.01, 0.5], "<f4", 255.0),
        ([np.nan, np.nan], "<f4", 255.0),  # nothing finite: 0..255
        ([0.0, 0.5], "<f8", 1.0),
    ],
)
def test_auto_source_max(values, dtype, expected):
    assert _auto_range(_cloud(values, dtype), "v").full_scale == expected


def test_empty_first_scan_counts_as_0_to_255():
    assert _auto_range(_cloud([], "<f4"), "v").full_scale == 255.0


def _with_i(cloud, values: np.ndarray):
    """``cloud`` (layout I_FIELD) with its float32 ``i`` field set to ``values``."""
    buf = np.frombuffer(bytearray(cloud.data), dtype=np.uint8).copy()
    buf.view("<f4").reshape(-1, 4)[:, 3] = values
    return dataclasses.replace(cloud, data=buf.tobytes())


@pytest.fixture(scope="module")
def plan_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plan") / "plan.mcap"
    write_ros2_mcap(
        path,
        {
            "/unit": [make_cloud("plain", 24, seed=1), make_cloud("plain", 24, seed=2)],
            "/i": [_with_i(make_cloud(I_FIELD, 24, seed=3), np.linspace(0, 200, 24))],
            "/none": [make_cloud("noint", 24, seed=4), make_cloud("noint", 24, seed=5)],
            "/gt": [make_cloud(GT, 24, seed=6)],
            "/x/labelled": [make_cloud("plain", 24, seed=7)],
        },
        chatter=1,
    )
    return path


def test_topic_plan_rules_notes_and_frames(plan_log):
    plan, notes = _plan()
    items = [plan.prepare(r) for r in _records(plan_log)]
    labelled = [it for it in items if it.points is not None]
    assert sorted({it.record.channel.topic for it in labelled}) == ["/i", "/none", "/unit"]
    assert plan.rules == {
        "/unit": "intensity 0..1 x 255 -> 0..255",
        "/i": "i 0..255 x 1 -> 0..255",
        "/none": "none (0)",
    }
    assert sorted(notes) == [
        "skipping /gt: its clouds already carry a label field (name it with --topic to label it)",
        "skipping /x/labelled: its clouds already carry a label field (name it with --topic to label it)",
        "warning: /none has no intensity field (looked for intensity, i, reflectivity, remission, "
        "reflectance (any case, or with a scalar_ prefix)); labelling with intensity 0",
    ]
    assert plan.seen_topics == {
        "/unit": "sensor_msgs/msg/PointCloud2",
        "/i": "sensor_msgs/msg/PointCloud2",
        "/none": "sensor_msgs/msg/PointCloud2",
        "/gt": "sensor_msgs/msg/PointCloud2",
        "/x/labelled": "sensor_msgs/msg/PointCloud2",
        "/chatter": "std_msgs/msg/String",
    }
    unit = [it for it in labelled if it.record.channel.topic == "/unit"]
    assert [it.frame_index for it in unit] == [0, 1]
    assert all(it.topic is unit[0].topic and it.cloud is not None for it in unit)
    np.testing.assert_allclose(
        unit[1].points[:, 3], np.nan_to_num(unit[1].cloud.column("intensity")) * 255, rtol=1e-6
    )
    none = [it for it in labelled if it.record.channel.topic == "/none"]
    assert none[0].topic.scale == 0.0 and not none[1].points[:, 3].any()
    skipped = [it for it in items if it.record.channel.topic in ("/gt", "/x/labelled", "/chatter")]
    assert len(skipped) == 3 and all(it.points is None and it.topic is None for it in skipped)


def test_named_topics_are_labelled_even_with_a_label_field(plan_log):
    plan, notes = _plan(topics=("/gt", "/x/labelled"), scale=2.0)
    items = [plan.prepare(r) for r in _records(plan_log)]
    assert sorted(it.record.channel.topic for it in items if it.points is not None) == ["/gt", "/x/labelled"]
    assert plan.rules == {"/gt": "none (0)", "/x/labelled": "intensity x 2 (--intensity-scale)"}
    x = next(it for it in items if it.points is not None and it.record.channel.topic == "/x/labelled")
    np.testing.assert_allclose(x.points[:, 3], np.nan_to_num(x.cloud.column("intensity")) * 2.0, rtol=1e-6)
    assert not any(n.startswith("skipping") for n in notes)


def test_intensity_range_of_the_preset(plan_log):
    plan, _ = _plan(intensity_max=1.0)
    for r in _records(plan_log):
        plan.prepare(r)
    assert plan.rules["/unit"] == "intensity 0..1 x 1 -> 0..1"


def test_a_non_cloud_named_topic_is_refused_with_its_type(plan_log):
    plan, _ = _plan(topics=("/chatter",))
    with pytest.raises(LogError) as err:
        for r in _records(plan_log):
            plan.prepare(r)
    assert str(err.value) == (
        "topic /chatter carries std_msgs/msg/String (cdr) messages, not a supported point cloud "
        "(sensor_msgs/PointCloud2 in ros1/cdr, foxglove.PointCloud in protobuf/json)"
    )


def test_a_preset_that_does_not_fit_is_warned_once_per_topic(tmp_path):
    path = tmp_path / "ring.mcap"
    write_ros2_mcap(path, {"/ring": [make_cloud("padded", 64, seed=i) for i in range(2)]}, chatter=0)
    plan, notes = _plan(preset=MICRO_NUSCENES)  # 32 rings vs 8 range-image rows
    for r in _records(path):
        plan.prepare(r)
    assert len(notes) == 1, notes
    assert notes[0].startswith("warning: /ring: the sensor does not fit preset nuscenes: ")
    assert "32 beams vs 8 range-image rows" in notes[0]
    plan, notes = _plan()  # no preset: no advice
    for r in _records(path):
        plan.prepare(r)
    assert notes == []


def test_bad_scans_fail_or_are_listed(tmp_path):
    clouds = [make_cloud("plain", 24, seed=i) for i in range(3)]
    clouds[1] = dataclasses.replace(clouds[1], data=clouds[1].data[:50])
    clouds.append(make_cloud("noint", 24, seed=9))  # the topic's first scan had an intensity field
    path = tmp_path / "bad.mcap"
    summary = write_ros2_mcap(path, {"/p": clouds}, chatter=0)
    times = [t for _, t in summary["lidar"]]
    plan, _ = _plan()
    recs = _records(path)
    plan.prepare(recs[0])
    with pytest.raises(LogError) as err:
        plan.prepare(recs[1])
    text = str(err.value)
    assert text.startswith(
        f"cannot decode the sensor_msgs/msg/PointCloud2 message on /p at log time {times[1]}: "
    )
    assert err.value.hint == "pass --bad-messages skip to copy such messages through unlabelled and go on"
    plan, _ = _plan()
    plan.skip_bad = True
    items = [plan.prepare(r) for r in recs]
    assert [it.points is not None for it in items] == [True, False, True, False]
    assert [(t, lt) for t, lt, _ in plan.bad] == [("/p", times[1]), ("/p", times[3])]
    assert plan.bad[1][2] == "no 'intensity' field, unlike the topic's first scan"
    assert "  " not in plan.bad[0][2] and "\n" not in plan.bad[0][2]
    assert [it.frame_index for it in items if it.points is not None] == [0, 1]


def test_records_that_are_no_messages_pass_through(plan_log):
    plan, _ = _plan()
    with open_source(plan_log) as src:
        others = [r for r in src.records() if not isinstance(r, MessageRecord)]
    assert others  # the metadata record and the attachment
    for r in others:
        item = plan.prepare(r)
        assert item.record is r and item.points is None and item.topic is None and item.copy


# --------------------------------------------------------------------------------- small job pieces
def test_resolve_weights(tmp_path, monkeypatch):
    import harpnext.inference.weights_file as wf

    assert resolve_weights(str(tmp_path / "w.safetensors")) == (tmp_path / "w.safetensors", False)
    demo = tmp_path / "demo.safetensors"
    demo.write_bytes(b"x")
    monkeypatch.setattr(wf, "DEMO_WEIGHTS", str(demo))
    assert resolve_weights(None) == (demo, True)
    monkeypatch.setattr(wf, "DEMO_WEIGHTS", str(tmp_path / "missing.safetensors"))
    with pytest.raises(WeightsError) as err:
        resolve_weights(None)
    assert (
        str(err.value) == "no weights given and no bundled demo weights in this install; pass --weights PATH"
    )


def test_put_waits_for_room_and_gives_up_on_stop():
    q: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()
    assert _put(q, "a", stop) is True and q.get_nowait() == "a"
    q.put("full")
    threading.Timer(0.12, q.get).start()  # room appears later: the item goes in
    assert _put(q, "b", stop) is True and q.get_nowait() == "b"
    q.put("full")
    threading.Timer(0.12, stop.set).start()
    t0 = time.perf_counter()
    assert _put(q, "c", stop) is False
    assert time.perf_counter() - t0 < 2.0 and q.get_nowait() == "full"
    assert _put(q, "d", stop) is False and q.empty()


def _drain(q: queue.Queue) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def test_decode_loop_puts_every_record_then_the_end(tmp_path):
    path = tmp_path / "in.mcap"
    _log(path, n=2, chatter=1, metadata=False, attachment=False)
    plan, _ = _plan()
    q: queue.Queue = queue.Queue()
    timings = {"read_decode": 0.0}
    with open_source(path) as src:
        _decode_loop(src, plan, q, threading.Event(), timings, ScanAssembler(note=print))
    items = _drain(q)
    assert items[-1] is _END and len(items) == 4
    assert [it.points is not None for it in items[:-1]] == [True, False, True]
    positions = [it.position for it in items[:-1]]
    assert all(0.0 < p <= 1.0 for p in positions) and positions == sorted(positions)
    assert 0.0 < timings["read_decode"] < 60.0


def test_decode_loop_hands_errors_over_and_stops_on_request(tmp_path):
    path = tmp_path / "in.mcap"
    _log(path, n=2, chatter=1)
    plan, _ = _plan(topics=("/chatter",))
    q: queue.Queue = queue.Queue()
    timings = {"read_decode": 0.0}
    with open_source(path) as src:
        _decode_loop(src, plan, q, threading.Event(), timings, ScanAssembler(note=print))
    items = _drain(q)
    assert isinstance(items[-1], LogError) and "not a supported point cloud" in str(items[-1])
    assert all(not isinstance(it, LogError) for it in items[:-1]) and timings["read_decode"] > 0.0
    stop = threading.Event()
    stop.set()
    timings = {"read_decode": 0.0}
    with open_source(path) as src:
        _decode_loop(src, _plan()[0], q, stop, timings, ScanAssembler(note=print))
    assert q.empty() and timings["read_decode"] == 0.0


def test_review_keeps_the_lowest_scores():
    w = _Writer(None, LabelSummary(output=Path("o")), _Progress(False), 0.0, review_scans=2)
    for score, t in ((0.9, 1), (0.1, 2), (0.5, 3), (0.3, 4), (0.3, 5), (0.95, 6)):
        w._keep_for_review(score, "/p", t)
    w.finish()
    assert w.summary.review == [(0.1, "/p", 2), (0.3, "/p", 4)]  # a tie keeps the first
    one = _Writer(None, LabelSummary(output=Path("o")), _Progress(False), 0.0, review_scans=1, threaded=False)
    one._keep_for_review(0.5, "/a", 1)
    one._keep_for_review(0.5, "/b", 2)
    one.finish()
    assert one.summary.review == [(0.5, "/a", 1)]


# ------------------------------------------------------------------------------------ run_label checks
def test_batch_size_below_one_is_refused(tmp_path, seg):
    _log(tmp_path / "in.mcap", n=1)
    with pytest.raises(InputError) as err:
        run_label(_opts(tmp_path / "in.mcap", tmp_path / "o.mcap", batch_size=0), segmenter=seg)
    assert str(err.value) == "--batch-size must be at least 1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]
    assert run_label(_opts(tmp_path / "in.mcap", tmp_path / "o.mcap", batch_size=1), segmenter=seg).scans == 1


def test_output_on_the_input_is_refused(tmp_path, seg):
    inp = tmp_path / "in.mcap"
    _log(inp, n=1)
    before = inp.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(inp)
    for out in (inp, link):
        with pytest.raises(InputError) as err:
            run_label(_opts(inp, out, overwrite=True), segmenter=seg)
        assert str(err.value) == f"{out}: the output would overwrite the input"
    assert inp.read_bytes() == before


def test_output_inside_an_input_bag_folder_is_refused(tmp_path, seg):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("not read: the output is refused first\n")
    out = bag / "labelled.mcap"
    with pytest.raises(InputError) as err:
        run_label(_opts(bag, out), segmenter=seg)
    assert str(err.value) == f"{out}: the output would be written inside the input bag folder"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml"]
    with pytest.raises(LogError) as err:  # beside the bag folder: refused only for its bad metadata
        run_label(_opts(bag, tmp_path / "bag.mcap"), segmenter=seg)
    assert "inside the input" not in str(err.value)
    scans = tmp_path / "scans"  # inside an input folder that is no bag: allowed
    scans.mkdir()
    np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32).tofile(scans / "000000.bin")
    assert run_label(_opts(scans, scans / "o.mcap"), segmenter=seg).scans == 1


def test_existing_output_needs_overwrite(tmp_path, seg):
    inp, out = tmp_path / "in.mcap", tmp_path / "o.mcap"
    _log(inp, n=1)
    out.write_bytes(b"precious")
    with pytest.raises(Exception, match="--overwrite"):
        run_label(_opts(inp, out), segmenter=seg)
    assert out.read_bytes() == b"precious"
    assert run_label(_opts(inp, out, overwrite=True), segmenter=seg).scans == 1
    assert read_mcap(out)["messages"]


def test_bad_messages_value_is_checked_before_any_output(tmp_path, seg):
    inp, out = tmp_path / "in.mcap", tmp_path / "o.mcap"
    _log(inp, n=1)
    with pytest.raises(InputError) as err:
        run_label(_opts(inp, out, bad_messages="maybe"), segmenter=seg)
    assert str(err.value) == "--bad-messages must be fail or skip, not 'maybe'"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


def _raw_mcap(path: Path, schemaless_topics: list[str]) -> None:
    """An MCAP (mcap library writer) holding one schemaless JSON message per topic, or nothing."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        for topic in schemaless_topics:
            ch = w.register_channel(topic, message_encoding="json", schema_id=0)
            w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()


def test_missing_topic_and_nothing_to_label(tmp_path, seg):
    inp = tmp_path / "in.mcap"
    _log(inp, n=1)
    with pytest.raises(LogError) as err:
        run_label(_opts(inp, tmp_path / "a.mcap", topics=("/nope", "/also")), segmenter=seg)
    assert str(err.value) == f"topic(s) not in {inp}: /also, /nope (topics: /chatter, /points)"
    chatter = tmp_path / "chatter.mcap"
    write_ros2_mcap(chatter, {"/gt": [make_cloud(GT, 10, seed=1)]}, chatter=2)  # /gt: labels already
    with pytest.raises(LogError) as err:
        run_label(_opts(chatter, tmp_path / "b.mcap"), segmenter=seg)
    assert str(err.value) == (
        f"{chatter}: no point clouds to label (sensor_msgs/PointCloud2, foxglove.PointCloud, "
        "velodyne_msgs/VelodyneScan or Ouster PacketMsg packets); "
        "topics: /chatter (std_msgs/msg/String), /gt (sensor_msgs/msg/PointCloud2)"
    )
    empty = tmp_path / "empty.mcap"
    _raw_mcap(empty, [])
    with pytest.raises(LogError) as err:
        run_label(_opts(empty, tmp_path / "c.mcap", topics=("/x",)), segmenter=seg)
    assert str(err.value) == f"topic(s) not in {empty}: /x (topics: none)"
    with pytest.raises(LogError) as err:
        run_label(_opts(empty, tmp_path / "c.mcap"), segmenter=seg)
    assert str(err.value).endswith("Ouster PacketMsg packets); topics: none")
    raw = tmp_path / "raw.mcap"
    _raw_mcap(raw, ["/raw"])
    with pytest.raises(LogError) as err:
        run_label(_opts(raw, tmp_path / "d.mcap"), segmenter=seg)
    assert str(err.value).endswith("Ouster PacketMsg packets); topics: /raw (schemaless)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chatter.mcap", "empty.mcap", "in.mcap", "raw.mcap"]


# ------------------------------------------------------------------------------------- whole small jobs
@pytest.mark.parametrize("overlap", [None, True])  # None: the CPU default, I/O between batches
def test_mcap_job_batches_orders_and_records_everything(tmp_path, seg, monkeypatch, overlap):
    inp, out = tmp_path / "in.mcap", tmp_path / "o.mcap"
    lidar = _log(inp, n=5, chatter=2)["lidar"]
    spy = PredictSpy(seg, monkeypatch)
    s = run_label(_opts(inp, out, batch_size=2, compression="lz4", overlap=overlap), segmenter=seg)
    assert spy.sizes == [2, 2, 1] and all(kw == {} for _, kw in spy.calls)
    res = read_mcap(out)
    assert res["library"] == f"harpnext {__version__}" and res["profile"] == "ros2"
    assert read_mcap_layout(out)["chunk_compression"] == ["lz4"]
    src = read_mcap(inp)["messages"]
    topics = [m[0] for m in res["messages"]]
    expected = []
    for m in src:
        expected.append(m[0])
        if m[0] == "/points":
            expected.append("/points/labelled")
    assert topics == expected  # each labelled cloud right after its source message, in log order
    assert [m for m in res["messages"] if m[0] != "/points/labelled"] == src
    assert [m[3] for m in res["messages"] if m[0] == "/points/labelled"] == [t for _, t in lidar]
    assert s.scans == 5 and s.topics == {"/points": 5} and s.messages == len(res["messages"])
    assert s.points == 5 * 40 and int(s.class_counts.sum()) == 5 * 40
    assert s.weights == "in-memory" and s.weights_sha256 == SHA and s.output == out
    assert s.class_names == get_labelset("nuscenes16").class_names
    assert s.bad_messages == [] and s.damage == [] and s.salvaged_at is None and s.review == []
    assert [(u.topic, u.log_time_ns) for u in s.scan_uncertainty] == lidar
    assert all(0.0 < v <= s.wall_s for v in s.timings.values()) and s.wall_s < 60.0
    meta = res["metadata"]["harpnext"]
    ls = get_labelset("nuscenes16")
    assert meta == {
        "version": __version__,
        "preset": "nuscenes",
        "labelset": "nuscenes16",
        "weights": "in-memory",
        "weights_sha256": SHA,
        "class_names": json.dumps(list(ls.class_names)),
        "class_colors": json.dumps([list(c) for c in ls.colors]),
        "ignore_index": "255",
        "label_field": "label (uint8)",
        "score_field": "score (float32)",
        "topics": json.dumps({"/points": "/points/labelled"}),
        "intensity": json.dumps({"/points": "intensity 0..1 x 255 -> 0..255"}),
        "source": "in.mcap",
        "source_container": "mcap",
        "source_profile": "ros2",
        "source_library": meta["source_library"],
        "salvaged_at": "",
        "device": "cpu",
        "precision": "fp32",
        "row_fill": "auto",
        "color_fields": "rgb (PointCloud2) / red, green, blue, alpha (foxglove.PointCloud)",
        "entropy_field": "",
        "low_score_threshold": "0.5",
        "uncertainty": uncertainty_json(s.scan_uncertainty, 0.5),
    }
    assert meta["source_library"] == read_mcap(inp)["library"] and meta["source_library"]
    assert res["metadata"]["recording"] == {"vehicle": "test-car", "driver": "pytest"}


def _chunks(path: Path) -> list[tuple[bytes, set[str]]]:
    """Each chunk record's body as in the file, with the topics of its messages."""
    from mcap.reader import make_reader

    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [
        (
            data[ci.chunk_start_offset + 9 : ci.chunk_start_offset + ci.chunk_length],
            {summary.channels[c].topic for c in ci.message_index_offsets},
        )
        for ci in summary.chunk_indexes
    ]


def _channel_ids(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {c.topic: c.id for c in make_reader(f).get_summary().channels.values()}


def _streamed(path: Path) -> list[tuple]:
    """(topic, log time, bytes) of every message, read front to back with every CRC checked."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics, out = {}, []
    with open(path, "rb") as f:
        for r in StreamReader(f, validate_crcs=True).records:
            if isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                out.append((topics[r.channel_id], r.log_time, bytes(r.data)))
    return out


@pytest.mark.parametrize("overlap", [None, True])
def test_an_mcap_input_in_our_compression_keeps_its_chunks_and_ids(tmp_path, seg, overlap):
    inp, out, lz = tmp_path / "in.mcap", tmp_path / "o.mcap", tmp_path / "lz4.mcap"
    _log(inp, n=6, chatter=3, chunk_size=2048)
    before = inp.read_bytes()
    s = run_label(_opts(inp, out, overlap=overlap), segmenter=seg)  # zstd, as the input
    theirs = [body for body, _ in _chunks(inp)]
    mine = _chunks(out)
    assert len(theirs) > 2 and [b for b, _ in mine if b in theirs] == theirs  # byte for byte, in order
    labelled = [topics for b, topics in mine if b not in theirs]
    assert labelled and all(topics == {"/points/labelled"} for topics in labelled)
    ids = _channel_ids(out)
    assert {t: i for t, i in ids.items() if t != "/points/labelled"} == _channel_ids(inp)  # ids kept
    assert ids["/points/labelled"] > max(_channel_ids(inp).values())
    # the same log as a job that writes every message itself (lz4: no chunk of the input fits)
    run_label(_opts(inp, lz, compression="lz4", overlap=overlap), segmenter=seg)
    assert not any(b in theirs for b, _ in _chunks(lz))
    in_order = read_mcap(out, log_time_order=True)["messages"]
    assert in_order == read_mcap(lz, log_time_order=True)["messages"]
    expected = []
    for m in read_mcap(inp)["messages"]:
        expected += [m[0], "/points/labelled"] if m[0] == "/points" else [m[0]]
    assert [m[0] for m in in_order] == expected  # each labelled cloud right after its source, in log time
    assert sorted(_streamed(out)) == sorted((m[0], m[3], m[6]) for m in in_order)  # streamed, CRCs checked
    assert s.messages == len(in_order) and s.scans == 6
    assert read_mcap(out)["metadata"]["recording"] == {"vehicle": "test-car", "driver": "pytest"}
    assert read_mcap(out)["attachments"] == read_mcap(inp)["attachments"]
    assert inp.read_bytes() == before


def _without_summary(src: Path, dst: Path) -> None:
    """``src`` up to its data end record, then a footer that points at no summary."""
    import struct

    data = src.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    footer = struct.pack("<BQQQI", 0x02, 20, 0, 0, 0)
    dst.write_bytes(data[:summary_start] + footer + data[-8:])


def test_without_a_summary_an_input_id_a_labelled_channel_took_is_renumbered(tmp_path, seg):
    """/chatter (input id 2) first appears after the first labelled cloud took id 2: it becomes 3,
    so its chunks are written message by message; the chunks holding only clouds are still copied."""
    full, inp, out = tmp_path / "full.mcap", tmp_path / "in.mcap", tmp_path / "o.mcap"
    _log(full, n=3, chatter=2, chunk_size=64, metadata=False, attachment=False)  # a chunk per message
    _without_summary(full, inp)
    assert _channel_ids(full) == {"/points": 1, "/chatter": 2}
    with open_source(inp) as src:
        assert src.summary_ids() == (frozenset(), frozenset())
    run_label(_opts(inp, out, batch_size=1), segmenter=seg)
    assert _channel_ids(out) == {"/points": 1, "/points/labelled": 2, "/chatter": 3}
    theirs = _chunks(full)
    mine = [b for b, _ in _chunks(out)]
    assert [b in mine for b, topics in theirs] == [topics == {"/points"} for _, topics in theirs]
    got = [(m[0], m[3], m[6]) for m in read_mcap(out, log_time_order=True)["messages"]]
    assert [m for m in got if m[0] != "/points/labelled"] == [
        (m[0], m[3], m[6]) for m in read_mcap(full)["messages"]
    ]
    assert [m[0] for m in got].count("/points/labelled") == 3
    assert sorted(_streamed(out)) == sorted(got)


def _labelled_fields(out: Path, suffix: str = "/labelled") -> list[str]:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    msg = next(m for m in read_mcap(out)["messages"] if m[0].endswith(suffix))
    return [f.name for f in ts.deserialize_cdr(msg[6], "sensor_msgs/msg/PointCloud2").fields]


def test_options_reach_the_sinks_and_the_metadata(tmp_path, seg, monkeypatch):
    inp = tmp_path / "in.mcap"
    _log(inp, n=3, chatter=0, metadata=False, attachment=False)
    spy = PredictSpy(seg, monkeypatch)
    out = tmp_path / "o.mcap"
    s = run_label(
        _opts(
            inp,
            out,
            batch_size=None,
            color=False,
            uncertainty=True,
            low_score_threshold=0.75,
            labelled_suffix="/sem",
            intensity_scale=0.5,
            compression="none",
            weights=tmp_path / "w.st",
        ),
        segmenter=seg,
    )
    assert spy.sizes == [1, 1, 1]  # batch size None: auto, one scan at a time on a CPU
    assert all(kw == {"uncertainty": True} for _, kw in spy.calls)
    assert _labelled_fields(out, "/sem") == ["x", "y", "z", "intensity", "label", "score", "entropy"]
    assert read_mcap_layout(out)["chunk_compression"] == [""]
    meta = read_mcap(out)["metadata"]["harpnext"]
    assert meta["color_fields"] == "" and meta["entropy_field"] == "entropy (float32, 0..1)"
    assert meta["low_score_threshold"] == "0.75" and meta["weights"] == "w.st"
    assert meta["topics"] == json.dumps({"/points": "/points/sem"})
    assert meta["intensity"] == json.dumps({"/points": "intensity x 0.5 (--intensity-scale)"})
    assert meta["uncertainty"] == uncertainty_json(s.scan_uncertainty, 0.75)
    assert s.weights == str(tmp_path / "w.st")
    run_label(_opts(inp, tmp_path / "c.mcap"), segmenter=seg)
    assert _labelled_fields(tmp_path / "c.mcap") == ["x", "y", "z", "intensity", "label", "score", "rgb"]


JOB_KEYS = [
    "harpnext.preset",
    "harpnext.weights_sha256",
    "harpnext.version",
    "harpnext.source",
    "harpnext.device",
    "harpnext.precision",
    "harpnext.row_fill",
    "harpnext.low_score_threshold",
]


def test_parquet_job_carries_the_job_metadata(tmp_path, seg):
    inp, out = tmp_path / "drive.mcap", tmp_path / "o.parquet"
    _log(inp, n=3, chatter=1)
    s = run_label(_opts(inp, out, low_score_threshold=0.25, compression="gzip"), segmenter=seg)
    table = pq.read_table(out)
    assert table.num_rows == 3 and s.messages == 3 and s.scans == 3
    assert table.column("dataset").to_pylist() == ["drive"] * 3
    assert table.column("topic").to_pylist() == ["/points"] * 3
    assert table.column("frame_index").to_pylist() == [0, 1, 2]
    meta = {k.decode(): v.decode() for k, v in pq.read_schema(out).metadata.items()}
    assert {k: meta.get(k) for k in JOB_KEYS} == {
        "harpnext.preset": "nuscenes",
        "harpnext.weights_sha256": SHA,
        "harpnext.version": __version__,
        "harpnext.source": "drive.mcap",
        "harpnext.device": "cpu",
        "harpnext.precision": "fp32",
        "harpnext.row_fill": "auto",
        "harpnext.low_score_threshold": "0.25",
    }
    assert pq.ParquetFile(out).metadata.row_group(0).column(0).compression == "GZIP"
    assert meta["harpnext.labelset"] == "nuscenes16"
    for labels, scores, low in zip(
        table.column("label").to_pylist(),
        table.column("score").to_pylist(),
        table.column("low_score_share").to_pylist(),
        strict=True,
    ):
        kept = np.asarray(scores, np.float32)[np.asarray(labels) != 255]
        assert low == pytest.approx(float(np.count_nonzero(kept < 0.25)) / max(kept.size, 1))
    again = run_label(_opts(inp, out, overwrite=True, compression="none"), segmenter=seg)
    assert again.scans == 3
    assert pq.ParquetFile(out).metadata.row_group(0).column(0).compression == "UNCOMPRESSED"
    np.testing.assert_allclose(
        table.column("mean_score").to_pylist(), [u.mean_score for u in s.scan_uncertainty]
    )


def test_review_scans_skip_clouds_without_a_labelled_point(tmp_path, seg):
    nan = make_cloud("plain", 24, seed=3, nan_every=1)
    clouds = [make_cloud("plain", 40, seed=1), nan, make_cloud("plain", 40, seed=2)]
    inp = tmp_path / "in.mcap"
    lidar = write_ros2_mcap(inp, {"/p": clouds}, chatter=0)["lidar"]
    s = run_label(_opts(inp, tmp_path / "o.mcap", review_scans=5), segmenter=seg)
    assert s.scans == 3
    means = {u.log_time_ns: u.mean_score for u in s.scan_uncertainty}
    expected = sorted((means[t], "/p", t) for _, t in (lidar[0], lidar[2]))
    assert s.review == expected
    assert run_label(_opts(inp, tmp_path / "p.mcap", review_scans=0), segmenter=seg).review == []


def test_skip_bad_messages_lists_them_in_the_metadata(tmp_path, seg):
    clouds = [make_cloud("plain", 24, seed=i) for i in range(3)]
    clouds[1] = dataclasses.replace(clouds[1], data=clouds[1].data[:50])
    inp, out = tmp_path / "in.mcap", tmp_path / "o.mcap"
    bad_time = write_ros2_mcap(inp, {"/p": clouds}, chatter=0)["lidar"][1][1]
    with pytest.raises(LogError, match=f"at log time {bad_time}"):
        run_label(_opts(inp, out), segmenter=seg)
    assert not out.exists()
    s = run_label(_opts(inp, out, bad_messages="skip"), segmenter=seg)
    assert s.scans == 2 and [(t, lt) for t, lt, _ in s.bad_messages] == [("/p", bad_time)]
    meta = read_mcap(out)["metadata"]["harpnext"]
    assert meta["bad_message_count"] == "1"
    assert json.loads(meta["bad_messages"]) == [
        {"topic": "/p", "log_time": bad_time, "reason": s.bad_messages[0][2]}
    ]
    in_time_order = read_mcap(out, log_time_order=True)["messages"]
    assert [m[0] for m in in_time_order] == ["/p", "/p/labelled", "/p", "/p", "/p/labelled"]


@pytest.mark.parametrize("overlap", [False, True])
def test_salvage_labels_what_comes_before_the_cut(tmp_path, seg, capsys, overlap):
    full, cut = tmp_path / "full.mcap", tmp_path / "cut.mcap"
    _log(full, n=4, points=40, chatter=2, chunk_size=256)
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError):
        run_label(_opts(cut, tmp_path / "a.mcap", overlap=overlap), segmenter=seg)
    assert not (tmp_path / "a.mcap").exists()
    capsys.readouterr()
    s = run_label(
        _opts(cut, tmp_path / "b.mcap", salvage=True, quiet=False, progress=False, overlap=overlap),
        segmenter=seg,
    )
    err = capsys.readouterr().err
    assert s.scans == 2 and len(s.damage) == 1 and s.damage[0].start > 0
    assert s.salvaged_at == f"byte {s.damage[0].start}"
    meta = read_mcap(tmp_path / "b.mcap")["metadata"]["harpnext"]
    assert meta["salvaged_at"] == s.salvaged_at and meta["salvage_damage"] == damage_json(s.damage)
    assert "  salvaged: 2 scans labelled; scans lost: not known (" in err and "why: 1 damaged region" in err
    whole = run_label(_opts(full, tmp_path / "c.mcap", salvage=True), segmenter=seg)
    assert whole.scans == 4 and whole.damage == [] and whole.salvaged_at is None
    assert "salvage_damage" not in read_mcap(tmp_path / "c.mcap")["metadata"]["harpnext"]


def test_not_quiet_prints_notes_and_the_summary(tmp_path, seg, capsys):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(
        inp, {"/n": [make_cloud("noint", 24, seed=1)], "/p": [make_cloud("plain", 24, seed=2)]}, chatter=0
    )
    capsys.readouterr()
    s = run_label(_opts(inp, tmp_path / "o.mcap", quiet=False, progress=False), segmenter=seg)
    err = capsys.readouterr().err
    assert "warning: /n has no intensity field" in err
    assert "warning: /p: the sensor does not fit preset nuscenes: " in err  # the job's preset advises
    assert "100%" not in err  # progress False: no bar
    assert err.rstrip("\n").endswith(s.format()) and "labelled 2 scans (48 points) on 2 topic(s)" in err
    run_label(_opts(inp, tmp_path / "q.mcap", quiet=True), segmenter=seg)
    assert capsys.readouterr().err == ""
    run_label(_opts(inp, tmp_path / "r.mcap", quiet=False, progress=None), segmenter=seg)
    err = capsys.readouterr().err
    assert "100%" not in err and "labelled 2 scans" in err  # stderr is no terminal: no bar


def test_progress_bar_ends_at_the_scan_count(tmp_path, seg, capsys):
    inp = tmp_path / "in.mcap"
    _log(inp, n=3)
    capsys.readouterr()
    run_label(_opts(inp, tmp_path / "o.mcap", quiet=True, progress=True), segmenter=seg)
    err = capsys.readouterr().err
    (line,) = [ln for ln in err.splitlines() if ln.startswith("labelling ")]
    assert re.search(r" 100% 3 scans, \d+\.\d scans/s ETA ", line), line
    assert " 3 scans, 0.0 scans/s" not in line  # the rate is scans per second since the start
    run_label(_opts(inp, tmp_path / "p.mcap", quiet=True, progress=None), segmenter=seg)
    assert capsys.readouterr().err == ""  # stderr is no terminal here


@pytest.mark.parametrize("overlap", [False, True])
def test_a_sink_error_fails_the_job_and_leaves_nothing(tmp_path, seg, overlap):
    inp, out = tmp_path / "in.mcap", tmp_path / "o.mcap"
    write_ros2_mcap(
        inp,
        {"/points/labelled": [make_cloud(GT, 20, seed=2)], "/points": [make_cloud("plain", 24, seed=1)]},
        chatter=0,
    )
    with pytest.raises(Exception, match="/points/labelled"):
        run_label(_opts(inp, out, overlap=overlap), segmenter=seg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


class CudaLike:
    """A Segmenter that says it runs on CUDA (it computes on the CPU): what picks the threaded I/O."""

    def __init__(self, seg: Segmenter):
        self.preset, self.class_names, self.weights_sha256 = seg.preset, seg.class_names, seg.weights_sha256
        self.predict, self.precision, self.device = seg.predict, seg.precision, torch.device("cuda", 0)


def test_the_io_runs_between_batches_on_the_cpu_and_beside_them_off_it(tmp_path, seg, monkeypatch):
    inp = tmp_path / "in.mcap"
    _log(inp, n=5, points=300, chatter=3, chunk_size=2048)  # several chunks in and out
    started: list[str] = []
    real_start = threading.Thread.start

    def start(self):
        started.append(self.name)
        real_start(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    threads: list[int | None] = []
    real_writer = mcap_sink_module.ChunkedWriter

    def writer(*args, **kw):
        threads.append(kw["threads"])
        return real_writer(*args, **kw)

    monkeypatch.setattr(mcap_sink_module, "ChunkedWriter", writer)
    cpu = run_label(_opts(inp, tmp_path / "cpu.mcap"), segmenter=seg)
    assert not any(n.startswith(("harpnext-", "mcap-compress")) for n in started)  # all in this thread
    assert threads == [0]
    cuda = run_label(_opts(inp, tmp_path / "cuda.mcap"), segmenter=CudaLike(seg))
    assert {"harpnext-decode", "harpnext-write"} <= set(started) and threads == [0, None]
    forced = run_label(_opts(inp, tmp_path / "forced.mcap", overlap=True), segmenter=seg)
    assert threads == [0, None, None]
    a, b, c = (read_mcap(tmp_path / f"{n}.mcap") for n in ("cpu", "cuda", "forced"))
    assert a["messages"] == b["messages"] == c["messages"] and len(a["messages"]) == 5 + 3 + 5
    assert a["metadata"]["recording"] == b["metadata"]["recording"]
    assert (cpu.scans, cpu.points) == (cuda.scans, cuda.points) == (forced.scans, forced.points) == (5, 1500)
    assert np.array_equal(cpu.class_counts, forced.class_counts)
    assert (tmp_path / "cpu.mcap").read_bytes() == (tmp_path / "forced.mcap").read_bytes()


def test_folder_output_from_scan_files(tmp_path, kitti_seg, seg):
    folder = tmp_path / "in" / "sequences" / "08" / "velodyne"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(2):
        pts = rng.normal(scale=10.0, size=(30 + i, 4)).astype(np.float32)
        pts.tofile(folder / f"{i:06d}.bin")
    out = tmp_path / "sub"
    s = run_label(_opts(tmp_path / "in", out, format="semantickitti"), segmenter=kitti_seg)
    assert s.scans == 2
    preds = sorted((out / "sequences" / "08" / "predictions").glob("*.label"))
    assert [p.name for p in preds] == ["000000.label", "000001.label"]
    assert [np.fromfile(p, "<u4").size for p in preds] == [30, 31]
    with pytest.raises(Exception, match="--overwrite"):
        run_label(_opts(tmp_path / "in", out, format="semantickitti"), segmenter=kitti_seg)
    assert (
        run_label(
            _opts(tmp_path / "in", out, format="semantickitti", overwrite=True), segmenter=kitti_seg
        ).scans
        == 2
    )
    file_out = tmp_path / "file"
    file_out.write_bytes(b"x")
    with pytest.raises(InputError) as err:
        run_label(
            _opts(tmp_path / "in", file_out, format="semantickitti", overwrite=True), segmenter=kitti_seg
        )
    assert str(err.value) == f"{file_out}: is a file; this output format writes a folder"


def test_weights_are_loaded_and_named_when_no_segmenter_is_given(tmp_path, capsys):
    from harpnext.inference.weights_file import DEMO_WEIGHTS, file_sha256

    chatter = tmp_path / "chatter.mcap"
    write_ros2_mcap(chatter, {}, chatter=1)
    sha = file_sha256(DEMO_WEIGHTS)[:12]
    capsys.readouterr()
    for weights, demo, precision in ((None, " (bundled demo)", "fp32"), (DEMO_WEIGHTS, "", "bf16")):
        with pytest.raises(LogError, match="no point clouds to label"):
            run_label(
                LabelOptions(chatter, tmp_path / "o.mcap", weights=weights, device="cpu", precision=precision)
            )
        err = capsys.readouterr().err
        assert (
            f"weights: {DEMO_WEIGHTS}{demo}, preset nuscenes, sha256 {sha}, "
            f"device cpu, precision {precision}\n" in err
        )
    with pytest.raises(WeightsError, match="not 'semantickitti'"):
        run_label(
            LabelOptions(chatter, tmp_path / "o.mcap", device="cpu", preset="semantickitti", quiet=True)
        )
    assert capsys.readouterr().err == ""


def test_weights_without_a_digest_record_an_empty_one(tmp_path, kitti_seg):
    inp = tmp_path / "in.mcap"
    _log(inp, n=1, chatter=0)
    s = run_label(_opts(inp, tmp_path / "o.mcap"), segmenter=kitti_seg)
    assert s.weights_sha256 is None and s.class_names == get_labelset("semantickitti19").class_names
    meta = read_mcap(tmp_path / "o.mcap")["metadata"]["harpnext"]
    assert (meta["weights_sha256"], meta["preset"], meta["labelset"]) == (
        "",
        "semantickitti",
        "semantickitti19",
    )
    assert meta["intensity"] == json.dumps({"/points": "intensity 0..1 x 1 -> 0..1"})
    run_label(_opts(inp, tmp_path / "o.parquet"), segmenter=kitti_seg)
    meta = {k.decode(): v.decode() for k, v in pq.read_schema(tmp_path / "o.parquet").metadata.items()}
    assert (meta["harpnext.weights_sha256"], meta["harpnext.preset"]) == ("", "semantickitti")


def _schemaless(topic: str, channel: int = 7) -> MessageRecord:
    return MessageRecord(ChannelInfo(channel, topic, "json", None), 5, 5, 0, b"{}")


def test_schemaless_channels_are_named_as_such(tmp_path, seg):
    plan, _ = _plan(topics=("/raw",))
    with pytest.raises(LogError) as err:
        plan.prepare(_schemaless("/raw"))
    assert str(err.value).startswith(
        "topic /raw carries schemaless (json) messages, not a supported point cloud"
    )
    plan, _ = _plan()
    item = plan.prepare(_schemaless("/raw"))
    assert item.points is None and plan.seen_topics == {"/raw": ""}
    assert plan.by_channel[7].selected is False and plan.by_channel[7].codec is None


# ------------------------------------------------------------------------------- the write thread
class RecordingSink:
    """Records what the write thread hands a sink; ``fail_on_copy`` raises on the first copy,
    ``gate`` (an Event) holds the first copy until it is set."""

    def __init__(self, fail_on_copy: bool = False, gate: threading.Event | None = None):
        self.copied: list = []
        self.scans: list = []
        self.fail_on_copy = fail_on_copy
        self.gate = gate
        self.entered = threading.Event()  # set once the write thread is inside copy()

    def copy(self, record) -> None:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(5.0)
        if self.fail_on_copy:
            raise ValueError("disk full")
        self.copied.append(record)

    def add_scan(self, scan) -> None:
        self.scans.append(scan)


class RecordingProgress:
    def __init__(self):
        self.updates: list[tuple] = []

    def update(self, fraction, scans, elapsed) -> None:
        self.updates.append((fraction, scans, elapsed))


@pytest.fixture(scope="module")
def items(tmp_path_factory):
    """Three prepared items of a small log: a cloud, a String message, a cloud."""
    path = tmp_path_factory.mktemp("items") / "in.mcap"
    _log(path, n=2, points=6, chatter=1, metadata=False, attachment=False)
    plan, _ = _plan()
    out = [plan.prepare(r) for r in _records(path)]
    for i, it in enumerate(out):
        it.position = (i + 1) / 4
    return out


def _prediction(labels, scores, entropy=None):
    from harpnext.inference.segmenter import Prediction

    return Prediction(np.asarray(labels, np.uint8), np.asarray(scores, np.float32), entropy)


@pytest.mark.parametrize("threaded", [True, False])
def test_writer_writes_in_order_and_counts(items, threaded):
    sink, progress = RecordingSink(), RecordingProgress()
    summary = LabelSummary(output=Path("o.mcap"))
    w = _Writer(
        sink, summary, progress, time.perf_counter() - 1.0, review_scans=3, threshold=0.6, threaded=threaded
    )
    a, chat, b = items
    ent = np.full(6, 0.25, np.float32)
    pa_ = _prediction([1, 1, 2, 255, 3, 1], [0.5, 0.9, 0.7, 0.0, 0.4, 1.0], ent)
    pb = _prediction([255] * 6, [0.0] * 6)  # nothing labelled: not a review candidate
    w.submit([(a, pa_), (chat, None)])
    w.submit([(chat, None)])  # nothing predicted: no progress step
    b.copy = False  # assembled from packets: labelled, not copied
    w.submit([(b, pb)])
    w.finish()
    assert sink.copied == [a.record, chat.record, chat.record]
    first = sink.scans[0]
    assert (first.record, first.cloud, first.codec, first.points) == (
        a.record,
        a.cloud,
        a.topic.codec,
        a.points,
    )
    assert first.labels is pa_.labels and first.scores is pa_.scores and first.entropy is ent
    assert first.frame_index == 0 and sink.scans[1].frame_index == 1 and sink.scans[1].entropy is None
    mean = float(np.float32([0.5, 0.9, 0.7, 0.4, 1.0]).mean(dtype=np.float64))
    assert first.mean_score == pytest.approx(mean) and first.low_score_share == pytest.approx(2 / 5)
    assert (sink.scans[1].mean_score, sink.scans[1].low_score_share) == (0.0, 1.0)
    assert summary.scans == 2 and summary.points == 12 and summary.topics == {"/points": 2}
    assert summary.class_counts[1] == 3 and summary.class_counts[2] == 1 and summary.class_counts[255] == 7
    assert int(summary.class_counts.sum()) == 12
    assert [(u.topic, u.log_time_ns) for u in summary.scan_uncertainty] == [
        ("/points", a.record.log_time),
        ("/points", b.record.log_time),
    ]
    assert summary.review == [(pytest.approx(mean), "/points", a.record.log_time)]
    assert [(f, n) for f, n, _ in progress.updates] == [(0.5, 1), (0.75, 2)]
    assert all(1.0 <= e < 60.0 for _, _, e in progress.updates)  # seconds since the job started
    assert 0.0 < summary.timings["encode_write"] < 60.0


def _wait_for_error(w: _Writer) -> None:
    deadline = time.monotonic() + 5.0
    while w.error is None and time.monotonic() < deadline:
        time.sleep(0.01)


def test_write_thread_hands_a_sink_error_to_the_caller(items):
    sink = RecordingSink(fail_on_copy=True)
    w = _Writer(sink, LabelSummary(output=Path("o")), RecordingProgress(), 0.0)
    w.submit([(items[1], None)])
    _wait_for_error(w)
    with pytest.raises(ValueError, match="disk full"):
        w.submit([(items[1], None)])
    with pytest.raises(ValueError, match="disk full"):
        w.finish()
    assert w.thread is not None and not w.thread.is_alive()


def test_an_inline_writer_raises_the_sink_error_at_once(items):
    w = _Writer(
        RecordingSink(fail_on_copy=True),
        LabelSummary(output=Path("o")),
        RecordingProgress(),
        0.0,
        threaded=False,
    )
    assert w.thread is None
    with pytest.raises(ValueError, match="disk full"):
        w.submit([(items[1], None)])
    w.close()  # nothing to stop


def test_write_thread_close_drops_what_is_queued(items):
    gate = threading.Event()
    sink = RecordingSink(gate=gate)
    w = _Writer(sink, LabelSummary(output=Path("o")), RecordingProgress(), 0.0)
    w.submit([(items[1], None)])  # held in copy() until the gate opens
    assert sink.entered.wait(5.0)  # the thread has taken the first batch before close() is called
    w.submit([(items[1], None)])  # queued behind it
    threading.Timer(0.1, gate.set).start()
    w.close()
    assert w.thread is not None and not w.thread.is_alive() and len(sink.copied) == 1
    assert isinstance(w.error, RuntimeError) and str(w.error) == "aborted"
    w.close()  # a stopped thread: nothing to do
    kept = _Writer(RecordingSink(fail_on_copy=True), LabelSummary(output=Path("o")), RecordingProgress(), 0.0)
    kept.submit([(items[1], None)])
    _wait_for_error(kept)
    kept.close()
    assert isinstance(kept.error, ValueError)  # the first error is kept


def test_progress_rate_is_zero_before_any_time_passed(capsys):
    for elapsed, rate in ((0.0, "0.0"), (0.5, "8.0"), (2.0, "2.0")):
        bar = _Progress(True)
        bar.update(0.25, 4, elapsed)
        bar.close()
        assert f" 25% 4 scans, {rate} scans/s ETA " in capsys.readouterr().err
    bar = _Progress(True)  # before the first update
    bar.close()
    assert " 0% 0 scans, 0.0 scans/s ETA " in capsys.readouterr().err


class MinimalSegmenter:
    """A real network behind only the interface ``run_label`` needs: no ``device``, no ``precision``."""

    def __init__(self, seg: Segmenter):
        self.preset, self.class_names, self.weights_sha256 = seg.preset, seg.class_names, None
        self.predict = seg.predict


def test_a_segmenter_without_device_or_precision(tmp_path, seg):
    inp = tmp_path / "in.mcap"
    _log(inp, n=1, chatter=0)
    minimal = MinimalSegmenter(seg)
    run_label(_opts(inp, tmp_path / "o.mcap", precision="bf16"), segmenter=minimal)
    meta = read_mcap(tmp_path / "o.mcap")["metadata"]["harpnext"]
    assert (meta["device"], meta["precision"], meta["weights_sha256"]) == ("", "bf16", "")
    run_label(_opts(inp, tmp_path / "o.parquet", precision="fp16"), segmenter=minimal)
    meta = {k.decode(): v.decode() for k, v in pq.read_schema(tmp_path / "o.parquet").metadata.items()}
    assert (meta["harpnext.device"], meta["harpnext.precision"], meta["harpnext.weights_sha256"]) == (
        "",
        "fp16",
        "",
    )


def test_velodyne_packets_are_assembled_and_described(tmp_path, seg):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    from tests.helpers.packets import vlp16_scans, write_velodyne_mcap

    inp = tmp_path / "vlp16.mcap"
    write_velodyne_mcap(inp, vlp16_scans(rotations=1))
    s = run_label(_opts(inp, tmp_path / "o.mcap", topics=("/velodyne_packets",)), segmenter=seg)
    assert s.scans == 1 and s.topics == {"/velodyne_packets": 1}
    res = read_mcap(tmp_path / "o.mcap")
    assert [m[0] for m in res["messages"]].count("/velodyne_packets/labelled") == 1
    copied = [m for m in res["messages"] if not m[0].endswith("/labelled")]
    assert copied == read_mcap(inp)["messages"]  # the packets copied once, the assembled cloud not at all
    meta = res["metadata"]["harpnext"]
    assert json.loads(meta["sensors"])["/velodyne_packets"]["model"] == "VLP16"
    missing = tmp_path / "missing.json"
    with pytest.raises(LogError) as err:
        run_label(_opts(inp, tmp_path / "m.mcap", sensor_metadata=missing), segmenter=seg)
    assert str(err.value).startswith(f"{missing}: cannot read the sensor metadata")
    assert not (tmp_path / "m.mcap").exists()


def test_write_thread_defaults_and_kind(items):
    sink = RecordingSink()
    w = _Writer(sink, LabelSummary(output=Path("o")), RecordingProgress(), 0.0)
    assert w.thread is not None and w.thread.name == "harpnext-write"
    assert w.thread.daemon  # never keeps a failed job's process alive
    w.submit([(items[0], _prediction([1, 2, 2, 3, 3, 3], [0.2, 0.4, 0.5, 0.6, 0.8, 1.0]))])
    w.finish()
    assert w.summary.review == []  # review_scans 0: nothing kept
    assert sink.scans[0].low_score_share == pytest.approx(2 / 6)  # default threshold 0.5


def test_fields_say_what_the_columns_of_scan_files_are(tmp_path, seg):
    folder = tmp_path / "scans"
    folder.mkdir()
    np.random.default_rng(2).normal(scale=8.0, size=(20, 5)).astype(np.float32).tofile(folder / "000000.bin")
    five = run_label(_opts(folder, tmp_path / "a.mcap", fields="x,y,z,intensity,_"), segmenter=seg)
    assert five.points == 20
    assert run_label(_opts(folder, tmp_path / "b.mcap"), segmenter=seg).points == 25  # read as 4 columns


def test_progress_follows_the_terminal_unless_quiet(tmp_path, seg, capsys, monkeypatch):
    inp = tmp_path / "in.mcap"
    _log(inp, n=1, chatter=0)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    run_label(_opts(inp, tmp_path / "a.mcap", quiet=False, progress=None), segmenter=seg)
    assert "labelling " in capsys.readouterr().err
    run_label(_opts(inp, tmp_path / "b.mcap", quiet=True, progress=None), segmenter=seg)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("kind", ["protobuf", "json"])
def test_foxglove_clouds_are_planned_from_their_schema(tmp_path, kind):
    from tests.helpers.logs import write_foxglove_json_mcap, write_foxglove_protobuf_mcap

    path = tmp_path / f"{kind}.mcap"
    writer = write_foxglove_protobuf_mcap if kind == "protobuf" else write_foxglove_json_mcap
    writer(path, {"/fox": [make_cloud("plain", 24, seed=1)]})
    plan, _ = _plan(topics=("/fox",))
    (item,) = [plan.prepare(r) for r in _records(path)]
    assert item.points is not None and item.points.shape == (24, 4)
    np.testing.assert_allclose(
        item.points[:, 3], np.nan_to_num(item.cloud.column("intensity")) * 255, rtol=1e-6
    )


def test_input_quirks_worked_around_are_noted(tmp_path, seg, capsys):
    from tests.helpers.logs import write_ros2_bag

    bag = tmp_path / "bag"
    write_ros2_bag(bag, {"/points": [make_cloud("plain", 24, seed=1)]}, chatter=0)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("serialization_format: cdr", "serialization_format: ''"))
    capsys.readouterr()
    s = run_label(_opts(bag, tmp_path / "o.mcap", quiet=False, progress=False), segmenter=seg)
    assert s.scans == 1
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == (
        f"note: {bag}: metadata.yaml gives no serialization_format for 2 topic(s) (/points, /chatter); "
        "read as cdr, as the ROS 2 tools do"
    )


def test_parquet_poses_come_from_the_tf_tree(tmp_path, seg):
    from harpnext.data import ScanDataset
    from pipeline.cli import main

    log, ds = tmp_path / "d.mcap", tmp_path / "ds"
    assert main(["synth", "-n", "1", "--sensor", "vlp16", "-o", str(log), "--dataset", str(ds), "-q"]) == 0
    out = tmp_path / "o.parquet"
    assert run_label(_opts(log, out, topics=("/lidar/points",)), segmenter=seg).scans == 1
    (pose,) = pq.read_table(out).column("pose").to_pylist()
    truth = ScanDataset(ds, "train").read_scan(0)["pose"]
    np.testing.assert_allclose(np.asarray(pose).reshape(4, 4), np.asarray(truth).reshape(4, 4), atol=1e-9)


def test_a_ctrl_c_between_opening_the_sink_and_starting_leaves_nothing(tmp_path, seg, monkeypatch):
    """The sink's temporary file exists before the job's own clean-up covers it: the job's last
    resort (``remove_own_temps``) takes it."""
    import pipeline.label.run as label_run

    def interrupted(job):
        assert any(tmp_path.glob(".o.mcap.tmp-*"))  # the window: made, not yet anyone's to abort
        raise KeyboardInterrupt

    _log(tmp_path / "in.mcap", n=2)
    monkeypatch.setattr(label_run, "_start_io", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_label(_opts(tmp_path / "in.mcap", tmp_path / "o.mcap"), segmenter=seg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]
