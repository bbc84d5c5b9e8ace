"""``harpnext fleet --tta 2 --temporal 1`` end to end: two simulated logs, the local engine, one worker."""

from __future__ import annotations

import dataclasses
import json

from pipeline.cli import main
from pipeline.synth import LIDAR_TOPIC, Drive, write_drive_mcap
from tests.helpers.logs import make_weights, read_mcap
from tests.helpers.training import MICRO_PRESET


def _thinned(scan, points):
    """``scan`` with every k-th point kept (its firing order, ring, time and labels with them)."""
    k = slice(None, None, max(1, len(scan.points) // points))
    return dataclasses.replace(
        scan, points=scan.points[k], ring=scan.ring[k], time=scan.time[k], label=scan.label[k]
    )


def test_fleet_with_tta_and_temporal_keeps_every_message_and_records_the_settings(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    drive = Drive(0, 3, "vlp16")
    thin = [_thinned(scan, 2000) for scan in drive.scans()]  # few points: the network's work stays small
    for i in (0, 1):  # the second log starts a scan later
        write_drive_mcap(src / f"drive{i}.mcap", drive, thin[i:])
    weights = make_weights(tmp_path / "random.safetensors", MICRO_PRESET)
    args = ["fleet", str(src), "-o", str(out), "-w", str(weights), "--device", "cpu", "--precision", "fp32"]
    code = main([*args, "--workers", "1", "--cpus-per-worker", "1", "-q", "--tta", "2", "--temporal", "1"])
    assert code == 0
    for i in (0, 1):
        original = read_mcap(src / f"drive{i}.mcap")["messages"]
        result = read_mcap(out / f"drive{i}.mcap")
        labelled, meta = result["messages"], result["metadata"]
        assert set(original) <= set(labelled)  # every input message, byte for byte
        assert len([m for m in labelled if m[0] == f"{LIDAR_TOPIC}/labelled"]) == 3 - i
        record = meta["harpnext"]
        assert record["tta_views"] == "2" and record["temporal_neighbours"] == "1"
        assert json.loads(record["pose_source"]) == {LIDAR_TOPIC: "tf"}
        assert json.loads(record["temporal_offsets"]) == {LIDAR_TOPIC: [5]}
