"""Ctrl-C on a fleet: the driver says what was kept and what will be labelled again, and leaves no
temporary file; the same command then finishes the fleet, labelling only what was not done."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from tests.helpers.fleet import (
    check_fleet,
    done_records,
    fleet_command,
    output_name,
    start_fleet,
    wait_for,
    write_fleet,
    writing,
)
from tests.helpers.logs import make_weights
from tests.helpers.signals import default_sigint
from tests.helpers.training import TINY_PRESET


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="signals a process group (Linux)")
def test_ctrl_c_keeps_the_done_logs_and_cleans_up(tmp_path):
    weights = make_weights(tmp_path / "random.safetensors", TINY_PRESET)  # a log long enough to catch
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src, scans=2)
    (src / "notes.txt").write_text("not a log")
    proc = start_fleet(fleet_command(src, out, weights), start_new_session=True, preexec_fn=default_sigint)
    try:
        wait_for(proc, "one log done and another being written", lambda: done_records(out) and writing(out))
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole process group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = err.decode()
    assert proc.returncode == 130, text
    kept = done_records(out)
    assert (
        f"interrupted: {len(kept)} of {len(logs)} logs done and kept ({len(kept)} labelled in this run)"
        in text
    )
    assert f"{len(logs) - len(kept)} not done will be labelled by the same command again" in text
    assert "nothing written" not in text
    assert writing(out) == []  # the interrupted log's temporary file is gone
    stamps = {rel: (out / output_name(rel, "mcap")).stat().st_mtime_ns for rel in kept}

    rerun = start_fleet([a for a in fleet_command(src, out, weights) if a != "-q"])  # with its summary
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err.decode()
    assert "1 file(s) found are not logs and were skipped" in err.decode()
    check_fleet(out, logs)
    assert {rel: (out / output_name(rel, "mcap")).stat().st_mtime_ns for rel in kept} == stamps
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert report["run"]["labelled_this_run"] == len(logs) - len(kept)
    assert report["run"]["not_logs"]["count"] == 1
    assert report["run"]["not_logs"]["first"][0]["path"].endswith("notes.txt")
