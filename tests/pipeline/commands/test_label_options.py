"""The wiring of ``harpnext label``'s options, each checked in the file it writes.

Every test here fails if its option is dropped between the command line and the job: the values
are read back from the output with pyarrow or the mcap reader.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from tests.helpers.datasets import make_semantickitti
from tests.helpers.logs import Layout, make_cloud, make_weights, read_mcap, write_ros2_mcap
from tests.helpers.signals import default_sigint
from tests.helpers.training import MICRO_KITTI_PRESET, MICRO_PRESET, TINY_PRESET

INT8 = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("intensity", "i1", 12, 1)], 16)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", MICRO_PRESET)


def _label(inp, out, weights, *extra) -> int:
    args = ["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu", "-q"]
    return main([*args, *extra])


def _intensity_rows(path: Path) -> list[np.ndarray]:
    table = pq.read_table(path, columns=["intensity"])
    return [np.asarray(v, np.float32) for v in table.column("intensity").to_pylist()]


def _with_intensity(cloud, values: np.ndarray):
    """``cloud`` with its float32 intensity field (layout "plain", offset 12) set to ``values``."""
    buf = np.frombuffer(bytearray(cloud.data), dtype=np.uint8)
    view = buf.view("<f4").reshape(-1, 4)
    view[:, 3] = values
    return dataclasses.replace(cloud, data=buf.tobytes(), intensity=values.astype(np.float64))


def test_intensity_scale_multiplies_raw_values(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    cloud = make_cloud("plain", 300, seed=1, nan_every=0)
    write_ros2_mcap(inp, {"/points": [cloud]}, chatter=0)
    raw = cloud.intensity.astype(np.float32)
    assert _label(inp, tmp_path / "auto.parquet", weights) == 0
    assert _label(inp, tmp_path / "x2.parquet", weights, "--intensity-scale", "2.0") == 0
    np.testing.assert_allclose(_intensity_rows(tmp_path / "auto.parquet")[0], raw * 255, rtol=1e-6)
    np.testing.assert_allclose(_intensity_rows(tmp_path / "x2.parquet")[0], raw * 2, rtol=1e-6)


def test_intensity_rule_is_decided_on_the_first_scan(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    first = make_cloud("plain", 300, seed=1, nan_every=0)  # 0..1: taken as 0..1, scaled by 255
    second = make_cloud("plain", 300, seed=2, nan_every=0)
    loud = np.linspace(0, 40, second.n).astype(np.float32)  # would be taken as 0..255 on its own
    write_ros2_mcap(inp, {"/points": [first, _with_intensity(second, loud)]}, chatter=0)
    out = tmp_path / "out.parquet"
    assert _label(inp, out, weights) == 0
    rows = _intensity_rows(out)
    np.testing.assert_allclose(rows[0], first.intensity.astype(np.float32) * 255, rtol=1e-6)
    np.testing.assert_allclose(rows[1], loud * 255, rtol=1e-6)  # the first scan's rule, kept
    rule = json.loads(pq.read_schema(out).metadata.get(b"harpnext.intensity", b"{}") or b"{}")
    assert rule == {} or "/points" in rule


@pytest.mark.parametrize(("preset", "factor"), [("nuscenes", 1.0), ("semantickitti", 1 / 255)])
def test_int8_intensity_is_taken_as_0_to_255(tmp_path, preset, factor):
    # values 0 and 1 only: a float field with these values would be taken as 0..1 instead
    micro = {"nuscenes": MICRO_PRESET, "semantickitti": MICRO_KITTI_PRESET}[preset]  # the preset's own rule
    weights = make_weights(tmp_path / f"{preset}.safetensors", preset=micro)
    cloud = make_cloud(INT8, 200, seed=3, nan_every=0)
    buf = np.frombuffer(bytearray(cloud.data), dtype=np.uint8).reshape(-1, 16).copy()
    buf[:, 12] = np.arange(len(buf)) % 2
    cloud = dataclasses.replace(cloud, data=buf.tobytes())
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [cloud]}, chatter=0)
    out = tmp_path / "out.parquet"
    assert _label(inp, out, weights, "--preset", preset) == 0
    expected = (np.arange(len(buf)) % 2).astype(np.float32) * np.float32(factor)
    np.testing.assert_allclose(_intensity_rows(out)[0], expected, rtol=1e-6)


def test_labelled_suffix_names_the_output_topic(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 200)]}, chatter=1)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights, "--labelled-suffix", "/semantic") == 0
    topics = {m[0] for m in read_mcap(out)["messages"]}
    assert topics == {"/points", "/chatter", "/points/semantic"}


def test_preset_must_match_the_weights(tmp_path, weights, capsys):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 200)]}, chatter=0)
    assert _label(inp, tmp_path / "ok.mcap", weights, "--preset", "nuscenes") == 0
    capsys.readouterr()
    assert _label(inp, tmp_path / "bad.mcap", weights, "--preset", "semantickitti") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "semantickitti" in err[0]
    assert not (tmp_path / "bad.mcap").exists()


def test_precision_reaches_the_network(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 400, nan_every=0)]}, chatter=0)
    scores = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / f"{precision}.parquet"
        assert _label(inp, out, weights, "--precision", precision) == 0
        scores[precision] = np.asarray(pq.read_table(out).column("score").to_pylist()[0], np.float32)
    # bf16 rounds every activation: the scores cannot all come out bit-identical to fp32
    assert scores["fp32"].shape == scores["bf16"].shape
    assert not np.array_equal(scores["fp32"], scores["bf16"])
    np.testing.assert_allclose(scores["fp32"], scores["bf16"], atol=0.1)


def test_repeated_topic_labels_exactly_those_topics(tmp_path, weights):
    inp = tmp_path / "in.mcap"
    clouds = {t: [make_cloud("plain", 150, seed=i)] for i, t in enumerate(("/a", "/b", "/c"))}
    write_ros2_mcap(inp, clouds, chatter=0)
    out = tmp_path / "out.mcap"
    assert _label(inp, out, weights, "--topic", "/a", "--topic", "/c") == 0
    topics = sorted({m[0] for m in read_mcap(out)["messages"]})
    assert topics == ["/a", "/a/labelled", "/b", "/c", "/c/labelled"]


def test_output_that_would_replace_the_input_is_refused(tmp_path, weights, capsys):
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 150)]}, chatter=1)
    before = inp.read_bytes()
    link = tmp_path / "same.mcap"
    link.symlink_to(inp)
    for out in (inp, link):
        capsys.readouterr()
        assert _label(inp, out, weights, "--overwrite") == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "overwrite the input" in err[0]
    assert inp.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "same.mcap"]


def test_converter_skips_a_scan_with_nan_points(tmp_path, capsys):
    root, out = tmp_path / "kitti", tmp_path / "out"
    truth = make_semantickitti(root, {"00": 3})
    bad = truth["frames"][("00", 1)]["points_file"]
    pts = np.fromfile(bad, dtype="<f4").reshape(-1, 4)
    pts[5, 1] = np.nan
    pts.tofile(bad)
    assert main(["convert", "semantickitti", str(root), "-o", str(out), "-q"]) == 0
    captured = capsys.readouterr()
    assert "00 frame 1 skipped" in captured.err and "NaN" in captured.err
    assert "1 skipped" in captured.out


def test_ctrl_c_during_label_exits_130_and_leaves_nothing(tmp_path):
    weights = make_weights(tmp_path / "w.safetensors", TINY_PRESET)  # slow enough to be caught mid-log
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 20_000, seed=i) for i in range(40)]}, chatter=0)
    before = inp.read_bytes()
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "labelled.mcap"
    cmd = [sys.executable, "-m", "pipeline", "label", str(inp), "-o", str(out), "--weights", str(weights)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    proc = subprocess.Popen(
        [*cmd, "--device", "cpu", "-q"],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
        preexec_fn=default_sigint,
    )
    deadline = time.monotonic() + 120
    while not any(out_dir.iterdir()) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # wait until it is writing its temporary output
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err
    assert list(out_dir.iterdir()) == []
    assert inp.read_bytes() == before


def test_a_ctrl_c_that_python_wrapped_in_another_error_still_exits_130(
    tmp_path, weights, capsys, monkeypatch
):
    """Python 3.11 turns a KeyboardInterrupt raised while a class is built (a lazy import's
    dataclass, ``__set_name__``) into a RuntimeError: it is still the user's Ctrl-C, not a bug."""
    import pipeline.label.run as label_run

    def wrapped(job):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise RuntimeError("Error calling __set_name__ on 'Field' instance 'topics'") from exc

    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 300)]}, chatter=0)
    monkeypatch.setattr(label_run, "_start_io", wrapped)
    assert _label(inp, tmp_path / "o.mcap", weights) == 130
    assert capsys.readouterr().err.strip() == "interrupted; nothing written"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


def test_a_ctrl_c_inside_exec_code_still_exits_130_under_python_m(tmp_path, weights):
    """A Ctrl-C that ends string-``exec`` code (how dataclasses build their methods, e.g. in a lazy
    import) made ``python -m pipeline`` die by SIGINT (-2) after printing its line: CPython 3.11
    marks it uncaught though the CLI caught it."""
    (tmp_path / "interrupted_cli.py").write_text(
        "import pipeline.label.run as label_run\n"
        "from pipeline.cli import main\n"
        "label_run._start_io = lambda job: exec('raise KeyboardInterrupt')\n"
        "main()\n"
    )
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 300)]}, chatter=0)
    root = Path(__file__).resolve().parents[3]
    cmd = ["label", str(inp), "-o", str(tmp_path / "o.mcap"), "--weights", str(weights), "--device", "cpu"]
    done = subprocess.run(
        [sys.executable, "-m", "interrupted_cli", *cmd, "-q"],
        env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{root}"},
        capture_output=True,
        timeout=120,
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr.decode().strip() == "interrupted; nothing written"
    assert not (tmp_path / "o.mcap").exists() and not list(tmp_path.glob(".o.mcap.tmp-*"))


def test_compile_reaches_the_network_and_a_failed_build_is_one_line(tmp_path, weights, capsys):
    """With no C++ compiler, ``--compile`` fails in the build (exit 1, one line, no output);
    the same job without it needs no compiler. Nothing is compiled for real here (see
    tests/harpnext/inference/test_compiled.py for that)."""
    import torch._dynamo
    import torch._inductor.config as inductor_config

    torch._dynamo.reset()
    no_compiler = {"cpp.cxx": ("/nonexistent/harpnext-test-c++",), "fx_graph_cache": False}
    inp = tmp_path / "in.mcap"
    write_ros2_mcap(inp, {"/points": [make_cloud("plain", 300, nan_every=0)]}, chatter=0)
    out = tmp_path / "o.parquet"
    with inductor_config.patch(no_compiler):
        assert _label(inp, out, weights, "--precision", "fp32", "--compile") == 1
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert err[-1].startswith("error: torch.compile could not build the network here (")
        assert err[-1].endswith("; run without --compile") and not any("Traceback" in e for e in err)
        assert not out.exists() and not list(tmp_path.glob(".o.parquet.tmp-*"))
        assert _label(inp, out, weights, "--precision", "fp32") == 0 and out.is_file()
    torch._dynamo.reset()
