"""``--bad-messages fail|skip``: one undecodable scan need not fail a long log."""

from __future__ import annotations

import dataclasses
import json

from pipeline.cli import main
from tests.helpers.logs import make_cloud, make_weights, read_mcap, write_ros2_mcap
from tests.helpers.training import MICRO_PRESET


def test_an_undecodable_scan_fails_by_default_and_is_copied_through_with_skip(tmp_path, capsys):
    import torch

    torch.set_num_threads(1)
    clouds = [make_cloud("plain", 300, seed=i) for i in range(3)]
    clouds[1] = dataclasses.replace(clouds[1], data=clouds[1].data[:100])  # fewer bytes than its points
    inp = tmp_path / "drive.mcap"
    summary = write_ros2_mcap(inp, {"/points": clouds}, chatter=1)
    bad_time = summary["lidar"][1][1]
    weights = make_weights(tmp_path / "w.safetensors", MICRO_PRESET)
    out = tmp_path / "out.mcap"
    args = ["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu"]
    capsys.readouterr()

    assert main(args) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]
    assert len(err) == 1 and "/points" in err[0] and str(bad_time) in err[0]
    assert "--bad-messages skip" in err[0] and not out.exists()

    assert main([*args, "--bad-messages", "skip"]) == 0
    text = capsys.readouterr().err
    assert "skipped 1 undecodable message(s)" in text and f"/points at log time {bad_time}" in text
    res = read_mcap(out)
    original = list(read_mcap(inp)["messages"])
    copied = [m for m in res["messages"] if not m[0].endswith("/labelled")]
    assert copied == original  # every message, the bad one included, copied byte for byte
    labelled = [m for m in res["messages"] if m[0] == "/points/labelled"]
    assert len(labelled) == 2 and bad_time not in [m[1] for m in labelled]
    meta = res["metadata"]["harpnext"]
    (bad,) = json.loads(meta["bad_messages"])
    assert meta["bad_message_count"] == "1"
    assert bad["topic"] == "/points" and bad["log_time"] == bad_time and "bytes" in bad["reason"]

    assert main([*args, "--bad-messages", "maybe", "--overwrite"]) == 2
