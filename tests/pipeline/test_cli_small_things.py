"""The small CLI promises: --debug in every --help, Ctrl-C, input checked before weights, bag-only message."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harpnext import Segmenter
from pipeline.cli import _command, main
from tests.helpers.signals import default_sigint

ROOT = Path(__file__).resolve().parents[2]


def test_debug_in_every_help(capsys):
    group = _command()
    todo, paths = [(group, [])], []
    while todo:
        cmd, path = todo.pop()
        paths.append(path)
        todo.extend((sub, [*path, name]) for name, sub in getattr(cmd, "commands", {}).items())
    assert len(paths) > 8
    for path in paths:
        assert main([*path, "--help"]) == 0
        assert "--debug" in capsys.readouterr().out, path


def test_bad_input_refused_before_weights(tmp_path, capsys):
    (tmp_path / "x.txt").write_text("hello")
    assert main(["label", str(tmp_path / "x.txt"), "-o", str(tmp_path / "o.mcap"), "-w", "/nonexistent"]) == 1
    err = capsys.readouterr().err
    # the input was refused first: the missing weights file was never opened
    assert "unrecognised first bytes" in err and "nonexistent" not in err


def test_inside_input_message_only_for_bags(tmp_path, capsys):
    (tmp_path / "scans").mkdir()
    np.zeros((10, 4), np.float32).tofile(tmp_path / "scans" / "000000.bin")
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert main(["label", str(bag), "-o", str(bag / "o.mcap")]) == 1
    assert "inside the input bag folder" in capsys.readouterr().err
    main(["label", str(tmp_path / "scans"), "-o", str(tmp_path / "scans" / "o.mcap"), "-w", "/nope"])
    assert "inside the input" not in capsys.readouterr().err


def test_from_weights_demo():
    seg = Segmenter.from_weights("demo", device="cpu")
    assert seg.preset.name == "nuscenes" and seg.weights_sha256


def test_ctrl_c_prints_one_line_and_exits_130(tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(400):
        rng.normal(scale=10, size=(2000, 4)).astype(np.float32).tofile(folder / f"{i:06d}.bin")
    out = tmp_path / "o.parquet"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "label", str(folder), "-o", str(out), "--precision", "fp32"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        env=env,
        text=True,
        preexec_fn=default_sigint,
    )
    first = proc.stderr.readline()  # the weights line: labelling has begun
    assert first.startswith("weights:"), first
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[-1] == "interrupted; nothing written", err
    assert not out.exists() and not list(tmp_path.glob(".o.parquet.tmp-*"))
