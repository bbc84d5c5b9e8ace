"""kill -9 of a worker and then of the driver, mid-write; the same command again finishes the fleet.

Every output must then be complete (read end to end by the mcap reader), each exactly once, with
no temporary file left in OUT, and the logs done before the kill must not be labelled again.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from tests.helpers.fleet import check_fleet, fleet_command, output_name, start_fleet, write_fleet
from tests.helpers.fleet import done_records as _done
from tests.helpers.fleet import wait_for as _wait_for
from tests.helpers.fleet import writing as _writing
from tests.helpers.logs import make_weights
from tests.helpers.training import TINY_PRESET


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    # the TINY network (16 x 96): a log takes long enough to be caught being written
    return make_weights(tmp_path_factory.mktemp("weights") / "random.safetensors", TINY_PRESET)


def _start(src, out, weights):
    return start_fleet(fleet_command(src, out, weights))


def _children(pid):
    """Every descendant of ``pid``; threads and processes that end while it looks are passed over."""
    kids = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:  # the process itself is gone
        return kids
    for task in tasks:
        try:
            children = (task / "children").read_text().split()
        except FileNotFoundError:  # the thread ended between the listing and the read
            continue
        for child in children:
            kids += [int(child), *_children(int(child))]
    return kids


def _workers(proc):
    """The pool's worker processes (not the resource tracker) under the driver."""
    found = []
    for pid in _children(proc.pid):
        try:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                found.append(pid)
        except FileNotFoundError:
            continue
    return found


def _gone(pid, limit=10.0):
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except FileNotFoundError:
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the workers through /proc (Linux)")
def test_kill9_worker_then_driver_then_rerun(tmp_path, weights):
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src, scans=2)
    proc = _start(src, out, weights)
    try:
        # a worker dies while writing the first log: the driver retries that log
        _wait_for(proc, "a log being written", lambda: _writing(out))
        victims = _workers(proc)
        assert victims
        for pid in victims:
            os.kill(pid, signal.SIGKILL)
        # then the driver dies once a log is done and another is being written
        _wait_for(proc, "one log done and another being written", lambda: _done(out) and _writing(out))
        workers = _workers(proc)
        done_before = _done(out)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        for pid in workers:  # the workers die with the driver (nothing keeps writing into OUT)
            assert _gone(pid)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert set(done_before) < set(logs)  # the kill came with a log being written (checked just before)
    stamps = {rel: (out / output_name(rel, "mcap")).stat().st_mtime_ns for rel in done_before}

    rerun = _start(src, out, weights)
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err.decode()
    check_fleet(out, logs)  # every output complete, each once, no temporary file left
    assert {rel: (out / output_name(rel, "mcap")).stat().st_mtime_ns for rel in done_before} == stamps
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert report["totals"]["done"] == len(logs)
    assert report["run"]["labelled_this_run"] == len(logs) - len(done_before)
