"""Benchmark of ``harpnext fleet``: the engines against single ``harpnext label`` runs of the same logs.

    python benchmarks/bench_fleet.py [--logs 8] [--scans 4] [--points 30000] [--device cpu]
                                     [--no-ray] [--json OUT]

Writes ``--logs`` synthetic ROS 2 MCAP logs (``bench_label.write_log``), then measures, in this one
run and on this one machine, in fresh processes each:

1. the sum of single ``harpnext label LOG -o OUT`` runs, one per log (each a new process that
   imports torch and loads the model: what a shell loop over the fleet costs);
2. ``harpnext fleet`` with the local engine and 1 worker, then 2 workers;
3. ``harpnext fleet --engine ray`` with 2 actors on a local Ray started by the command, and Ray's
   start-up cost on its own (``ray.init`` + 2 actors with their model loaded, from report.json).

Prints a table of wall time, scans/s and the overhead of each against the summed single runs
(negative: faster). Without ``--weights`` a fresh random network is used (speed does not depend
on the weights).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_label import write_log  # noqa: E402 - the sibling benchmark's log writer


def _run(args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pipeline", *args], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"harpnext {' '.join(args[:1])} failed ({proc.returncode}): {proc.stderr.strip()}")
    return wall


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=int, default=8)
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray engine")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="harpnext-bench-fleet-"))
    src = work / "logs"
    src.mkdir()
    for i in range(a.logs):
        write_log(src / f"drive{i:02d}.mcap", a.scans, a.points, seed=i)
    weights = a.weights
    if weights is None:
        from harpnext import Segmenter
        from harpnext.inference.weights_file import save_weights

        seg = Segmenter(preset="nuscenes", device="cpu")
        weights = work / "random.safetensors"
        save_weights(seg.model, weights, seg.preset)
    common = ["-w", str(weights), "--device", a.device, "-q"]
    total_scans = a.logs * a.scans

    rows: list[dict] = []
    single = 0.0
    (work / "single").mkdir()
    for log in sorted(src.iterdir()):
        single += _run(["label", str(log), "-o", str(work / "single" / log.name), *common])
    rows.append({"run": f"{a.logs} x harpnext label (sum)", "wall_s": single})

    configs = [("local, 1 worker", ["--workers", "1"]), ("local, 2 workers", ["--workers", "2"])]
    if not a.no_ray:
        configs.append(("ray, 2 actors", ["--engine", "ray", "--workers", "2", "--cpus-per-worker", "1"]))
    for name, extra in configs:
        out = work / name.replace(" ", "").replace(",", "_")
        wall = _run(["fleet", str(src), "-o", str(out), *common, *extra])
        report = json.loads((out / "_harpnext" / "report.json").read_text())
        assert report["totals"]["done"] == a.logs and report["totals"]["scans"] == total_scans
        rows.append(
            {
                "run": f"harpnext fleet, {name}",
                "wall_s": wall,
                "engine_start_s": report["run"]["engine_start_s"],
            }
        )

    for r in rows:
        r["scans_per_s"] = total_scans / r["wall_s"]
        r["vs_single_runs"] = r["wall_s"] / single - 1.0
    print(f"{a.logs} logs x {a.scans} scans x {a.points} points, device {a.device}, {os.cpu_count()} CPUs")
    print(f"| {'run':<40} | {'wall s':>8} | {'scans/s':>8} | {'vs summed single runs':>22} |")
    print(f"|{'-' * 42}|{'-' * 10}|{'-' * 10}|{'-' * 24}|")
    for r in rows:
        cells = f"{r['wall_s']:8.2f} | {r['scans_per_s']:8.2f} | {r['vs_single_runs']:+22.1%}"
        print(f"| {r['run']:<40} | {cells} |")
    ray_row = next((r for r in rows if r["run"].endswith("ray, 2 actors")), None)
    if ray_row is not None:
        start = ray_row["engine_start_s"]
        print(f"Ray start-up (ray.init + 2 actors with their model), included above: {start:.2f} s")
    result = {"logs": a.logs, "scans": a.scans, "points": a.points, "device": a.device, "rows": rows}
    if a.json:
        a.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
