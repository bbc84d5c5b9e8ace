"""``harpnext fleet --engine ray --address auto`` on a real three-node cluster on this machine.

A head with no CPUs and two worker nodes of one CPU each (separate raylets, ``ray start`` one
after another). The fleet spreads over both workers (each log's Ray node id is in the report);
once both nodes have labelled a log, one worker node is killed (its raylet and its processes, by
pid) with logs in flight. Every log must end labelled exactly once on the surviving node, with no
temporary file left and a consistent manifest; the cluster is always stopped.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.fleet.local_cluster import LocalCluster, free_port
from tests.helpers.fleet import check_fleet, start_fleet, wait_for, write_fleet, writing
from tests.helpers.logs import make_weights

pytest.importorskip("ray", reason="the ray extra is not installed")


def _done_nodes(out: Path) -> set[str]:
    """The Ray node ids of the done status records under OUT so far."""
    nodes = set()
    for p in (out / "_harpnext" / "records").glob("*.json"):
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if rec["status"] == "done":
            nodes.add(rec["node"])
    return nodes


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="finds the raylets through /proc (Linux)")
def test_fleet_over_two_nodes_survives_losing_one(tmp_path):
    import sys

    weights = make_weights(tmp_path / "random.safetensors")
    src, out = tmp_path / "in", tmp_path / "out"
    logs = write_fleet(src, scans=2, copies=3)  # 9 logs: a window to kill a node mid-write
    cmd = [sys.executable, "-m", "pipeline", "fleet", str(src), "-o", str(out), "-w", str(weights)]
    cmd += ["--device", "cpu", "-q", "--engine", "ray", "--address", "auto", "--workers", "2"]
    cluster = LocalCluster()
    try:
        cluster.start(workers=2, cpus=1)
        os.environ["RAY_ADDRESS"] = cluster.address  # what --address auto resolves (not a stale cluster)
        try:
            proc = start_fleet(cmd)
        finally:
            os.environ.pop("RAY_ADDRESS")
        try:
            wait_for(
                proc, "logs done on both nodes", lambda: len(_done_nodes(out)) == 2 and writing(out), 300
            )
            cluster.kill_node(1)
            _, err = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        cluster.stop()
    assert proc.returncode == 0, err.decode()
    check_fleet(out, logs)  # every output complete, exactly once, no temporary file
    manifest = pq.read_table(out / "_harpnext" / "manifest.parquet").to_pylist()
    assert sorted(r["rel"] for r in manifest) == sorted(logs)
    assert {r["status"] for r in manifest} == {"done"}
    assert max(r["attempts"] for r in manifest) >= 2  # the lost node's log, retried on the survivor
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    assert len({r["node"] for r in report["inputs"]}) == 2  # both workers labelled
    assert report["run"]["labelled_this_run"] == len(logs)


def test_no_address_is_a_fresh_local_ray_and_a_gone_cluster_one_line(tmp_path, monkeypatch):
    import time

    import ray

    from harpnext.errors import InputError
    from pipeline.fleet.ray_cluster import check_reachable, connect

    dead = f"127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    with pytest.raises(InputError, match=f"cannot reach the Ray cluster at {dead}") as err:
        check_reachable(ray, dead)
    assert time.monotonic() - t0 < 10 and "\n" not in str(err.value)
    monkeypatch.setenv("RAY_ADDRESS", dead)  # what a cluster gone since would leave behind
    with pytest.raises(InputError, match="cannot reach"):
        check_reachable(ray, "auto")
    assert not ray.is_initialized()
    try:
        assert connect(ray, None)  # ignores RAY_ADDRESS: a local Ray of its own
        assert any(n["Alive"] for n in ray.nodes())
    finally:
        ray.shutdown()


def _closed_port() -> int:
    return free_port()  # bound and released: nothing listens there
