"""The fleet's local temporary folders: one parent per run, swept of what dead workers left."""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile

from pipeline.fleet.storage import run_temp_root, sweep_run_temps, worker_temp_dir


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_sweep_removes_dead_workers_folders_only(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    out = "s3://labels/v1"
    mine = worker_temp_dir(out)  # this process: alive
    assert mine.parent == run_temp_root(out) and mine.parent.parent == tmp_path
    (mine / "in").mkdir()
    host = socket.gethostname()
    dead = run_temp_root(out) / f"{host}-{_dead_pid()}-abc123de"
    (dead / "in").mkdir(parents=True)
    (dead / "in" / "log.bag").write_bytes(b"x" * 100)
    elsewhere = run_temp_root(out) / f"not-{host}-{_dead_pid()}-abc123de"  # another machine's
    elsewhere.mkdir()
    other_run = worker_temp_dir("s3://labels/v2")

    assert sweep_run_temps(out) == 1
    assert not dead.exists() and mine.is_dir() and elsewhere.is_dir() and other_run.is_dir()
    assert run_temp_root("s3://labels/v1/") == run_temp_root(out)  # the same run, however spelled

    mine.rename(run_temp_root(out) / f"{host}-{_dead_pid()}-zz")  # this worker killed: its pid gone
    elsewhere.rmdir()
    assert sweep_run_temps(out) == 1
    assert not run_temp_root(out).exists()  # empty: the parent goes too
    assert sweep_run_temps(out) == 0 and other_run.is_dir()
