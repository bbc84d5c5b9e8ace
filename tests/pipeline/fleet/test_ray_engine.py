"""``harpnext fleet --engine ray`` on a real local Ray (2 CPUs, no dashboard): 3 logs, 2 actors.

One actor is killed (SIGKILL) while it writes a log: the engine replaces it and the log is retried.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from tests.helpers.fleet import check_fleet, write_fleet
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_PRESET, TINY_PRESET

ray = pytest.importorskip("ray", reason="the ray extra is not installed")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="finds the actors through /proc (Linux)")
def test_ray_labels_a_fleet_with_two_actors(tmp_path, local_ray):
    weights = make_weights(tmp_path / "random.safetensors", TINY_PRESET)  # TINY: a log takes a while
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src, scans=2)  # two scans: a window to catch an actor mid-write
    args = ["fleet", str(src), "-o", str(out), "-w", str(weights), "--device", "cpu", "-q"]
    args += ["--engine", "ray", "--workers", "2", "--cpus-per-worker", "1", "--format", "parquet"]
    result = {}
    run = threading.Thread(target=lambda: result.setdefault("rc", main(args)))
    run.start()
    killed = _kill_a_busy_actor(out, run)
    run.join(300)
    assert result.get("rc") == 0
    assert killed, "no actor was caught writing a log"
    check_fleet(out, logs, fmt="parquet")  # read back with pyarrow, each once, no temporary file
    manifest = pq.read_table(out / "_harpnext" / "manifest.parquet").to_pylist()
    assert max(r["attempts"] for r in manifest) == 2  # the killed actor's log, retried once
    table = pq.read_table(out / "day1" / "drive0.parquet")
    assert table.schema.metadata[b"harpnext.source"] == b"drive0.mcap"
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert report["run"]["engine"] == "ray" and report["totals"]["done"] == 3
    assert sum(w["scans"] for w in report["workers"]) == 6
    assert ray.is_initialized()  # the engine used the Ray it found and left it running

    # resume works the same with Ray: nothing left to do, no actor started
    assert main(args) == 0
    assert json.loads((out / "_harpnext" / "report.json").read_text())["run"]["labelled_this_run"] == 0


def _busy_actors() -> list[int]:
    """Pids of the actor processes running ``label`` right now (Ray names its processes so)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(b"ray::_LabelActor.label"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _kill_a_busy_actor(out, run, limit=240.0) -> bool:
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end and run.is_alive():
        if any(".tmp-" in p.name for p in out.rglob("*")):
            busy = _busy_actors()
            if busy:
                os.kill(busy[0], signal.SIGKILL)
                return True
        time.sleep(0.01)
    return False


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="reads the actors' environment in /proc (Linux)")
def test_actors_start_with_the_malloc_settings(tmp_path, local_ray):
    # Ray's own threads hold malloc arenas before the actor's code runs, where mallopt no longer
    # caps them (an actor's RSS grew ~30 MiB per 16-scan log): the settings go in at the actor's start
    from harpnext.inference.allocator import malloc_environment
    from pipeline.fleet.ray_engine import RayEngine
    from pipeline.label import LabelOptions

    want = malloc_environment()
    assert want  # nothing in this environment overrides glibc's malloc
    weights = make_weights(tmp_path / "w.safetensors", MICRO_PRESET)
    template = LabelOptions(input=tmp_path, output=tmp_path, weights=weights)
    engine = RayEngine(template, str(tmp_path / "out"), "mcap", workers=1, cpus_per_worker=1.0)
    try:
        envs = [_environ(pid) for pid in _actor_pids(b"ray::_LabelActor")]
    finally:
        engine.close()
    assert envs, "no actor process found"
    for env in envs:
        assert {k: env.get(k) for k in want} == want


def _actor_pids(prefix: bytes) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(prefix):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    return dict(item.split("=", 1) for item in raw.decode(errors="replace").split("\0") if "=" in item)
