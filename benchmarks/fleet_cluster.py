"""Benchmark of ``harpnext fleet`` on a real multi-node Ray cluster on one machine, with a node lost.

    python benchmarks/fleet_cluster.py [--logs 10] [--scans 2] [--points 3000] [--kill-after 2]
                                       [--no-kill | --kill-driver] [--json OUT]

Starts a head with no CPUs and two worker nodes of one CPU each (``ray start``, one after another,
each its own raylet), labels ``--logs`` synthetic MCAP logs with ``--engine ray --address auto
--workers 2``, and once ``--kill-after`` logs are done kills one worker node (its raylet and every
process under it). Prints a table: the logs each node labelled, the logs labelled of those given,
duplicates (outputs written twice), leftovers (temporary files), the run's wall time (its
``report.json``), the sum of its label times over both actors, and the actor time not spent labelling
per log labelled this run (2 x wall - label sum, over the logs: start-up, the lost node's unfinished
log, scheduling). Always stops the cluster.

With ``--kill-driver`` the driver is killed instead (SIGKILL, once ``--kill-after`` logs are done)
and the same command run again: the table then also says whether the logs done before the kill
were left untouched (their outputs' mtimes) and how many the rerun labelled.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT)]

from bench_label import write_log  # noqa: E402 - the sibling benchmark's log writer

from pipeline.fleet.local_cluster import LocalCluster  # noqa: E402 - the cluster the test starts too

WORKERS = 2  # one actor per worker node


def _done(out: Path) -> int:
    n = 0
    for p in (out / "_harpnext" / "records").glob("*.json"):
        try:
            n += json.loads(p.read_text())["status"] == "done"
        except (OSError, ValueError):
            continue
    return n


def _fleet(src: Path, out: Path, weights: Path, cluster: LocalCluster, kill_after: int | None) -> float:
    """Run the fleet on ``cluster``; kill worker node 1 once ``kill_after`` logs are done."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": cluster.address}
    cmd = [sys.executable, "-m", "pipeline", "fleet", str(src), "-o", str(out), "-w", str(weights)]
    cmd += ["--device", "cpu", "-q", "--engine", "ray", "--address", "auto", "--workers", str(WORKERS)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE)
    try:
        while kill_after is not None and proc.poll() is None and _done(out) < kill_after:
            time.sleep(0.05)
        if kill_after is not None and proc.poll() is None:
            cluster.kill_node(1)
        _, err = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
    if proc.returncode != 0:
        raise SystemExit(f"harpnext fleet failed ({proc.returncode}): {err.decode().strip()}")
    return time.perf_counter() - t0


def _stamps(out: Path) -> dict[str, int]:
    """The mtime of the output of every log with a done record (the record files of an unfinished run)."""
    stamps = {}
    for p in (out / "_harpnext" / "records").glob("*.json"):
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if rec["status"] == "done":
            stamps[rec["output"]] = Path(rec["output"]).stat().st_mtime_ns
    return stamps


def _driver_killed(src: Path, out: Path, weights: Path, cluster: LocalCluster, kill_after: int) -> dict:
    """Kill the driver (SIGKILL) once ``kill_after`` logs are done, then rerun it: what the rerun redid."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": cluster.address}
    cmd = [sys.executable, "-m", "pipeline", "fleet", str(src), "-o", str(out), "-w", str(weights)]
    cmd += ["--device", "cpu", "-q", "--engine", "ray", "--address", "auto", "--workers", str(WORKERS)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
    try:
        while proc.poll() is None and _done(out) < kill_after:
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = _stamps(out)
    wall = _fleet(src, out, weights, cluster, None)
    after = {o: Path(o).stat().st_mtime_ns for o in before}
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    return {
        "done_at_kill": len(before),
        "kept_untouched": sum(after[o] == t for o, t in before.items()),
        "rerun_labelled": report["run"]["labelled_this_run"],
        "rerun_wall_s": wall,
    }


def _table(out: Path, logs: int) -> dict:
    report = json.loads((out / "_harpnext" / "report.json").read_text())
    by_node: dict[str, int] = {}
    for row in report["inputs"]:
        by_node[row["node"][:12]] = by_node.get(row["node"][:12], 0) + (row["status"] == "done")
    outputs = [p for p in out.rglob("*.mcap") if "_harpnext" not in p.parts]
    leftovers = [p for p in out.rglob("*") if ".tmp-" in p.name]
    run = report["run"]
    return {
        "by_node": by_node,
        "labelled": report["totals"].get("done", 0),
        "logs": logs,
        "duplicates": len(outputs) - len({p.name for p in outputs}),
        "leftovers": len(leftovers),
        "retried": report["run"].get("retried", 0),
        "wall_s": run["wall_s"],
        "label_s": run["label_s"],
        "engine_start_s": run["engine_start_s"],
        "idle_actor_s_per_log": (WORKERS * run["wall_s"] - run["label_s"]) / max(run["labelled_this_run"], 1),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=int, default=10)
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--kill-after", type=int, default=2)
    ap.add_argument("--no-kill", action="store_true")
    ap.add_argument("--kill-driver", action="store_true", help="kill the driver, not a node, then rerun")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="harpnext-fleet-cluster-"))
    src = work / "logs"
    src.mkdir()
    for i in range(a.logs):
        write_log(src / f"drive{i:02d}.mcap", a.scans, a.points, seed=i)
    from harpnext import Segmenter
    from harpnext.inference.weights_file import save_weights

    seg = Segmenter(preset="nuscenes", device="cpu")
    weights = work / "random.safetensors"
    save_weights(seg.model, weights, seg.preset)
    cluster = LocalCluster()
    try:
        cluster.start(workers=2, cpus=1)
        if a.kill_driver:
            rerun = _driver_killed(src, work / "out", weights, cluster, a.kill_after)
        else:
            _fleet(src, work / "out", weights, cluster, None if a.no_kill else a.kill_after)
    finally:
        cluster.stop()
    row = _table(work / "out", a.logs)
    if a.kill_driver:
        row |= rerun
    print(f"{a.logs} logs x {a.scans} scans x {a.points} points; head 0 CPUs + 2 nodes x 1 CPU")
    print("| node | logs labelled |\n|---|---|")
    for node, n in sorted(row["by_node"].items()):
        print(f"| {node} | {n} |")
    print(
        "| labelled | duplicates | leftovers | retried | wall s | label s (2 actors) | start s "
        "| idle actor-s/log |"
        "\n|---|---|---|---|---|---|---|---|"
    )
    print(
        f"| {row['labelled']}/{row['logs']} | {row['duplicates']} | {row['leftovers']} | {row['retried']} "
        f"| {row['wall_s']:.1f} | {row['label_s']:.1f} | {row['engine_start_s']:.1f} "
        f"| {row['idle_actor_s_per_log']:.2f} |"
    )
    if a.kill_driver:
        print("| driver killed after | left untouched by the rerun | labelled by the rerun |\n|---|---|---|")
        print(f"| {row['done_at_kill']} logs | {row['kept_untouched']} | {row['rerun_labelled']} |")
    if a.json:
        a.json.write_text(json.dumps(row, indent=2))
    return row


if __name__ == "__main__":
    main()
