"""Benchmark of ``harpnext fleet`` at scale: the driver's memory against the fleet's size, per-log overhead.

    python benchmarks/bench_fleet_scale.py [--listing 100,1000,10000] [--logs 1000] [--scans 2]
                                           [--points 300] [--engines local,ray]
                                           [--network full|tiny] [--json OUT]

(a) Driver peak RSS, each size in a fresh process: ``--listing`` logs (empty ``.mcap`` files, 1,000
to a folder), each with an output and a done record as an earlier run left them (record files, the
class counts and review scans of a labelled log in each). ``run_fleet`` then lists the logs, reads
the manifest, finds every log done, compacts the records into ``manifest.parquet`` and writes
``report.json``: the whole driver but the labelling. Run twice: from the record files (what a killed
run leaves), then from ``manifest.parquet`` (a rerun). The growth from the smallest size is what
matters (torch and pyarrow are imported either way).

(b) Per-log overhead: ``--logs`` copies of one ``--scans``-scan log of ``--points`` points, labelled by
``harpnext fleet`` with one worker on the local engine and on Ray (a fresh local Ray). The overhead is
the fleet's wall time (its ``report.json``) minus the sum of its label times, per log; Ray's is shown
with and without its start-up (``ray.init``, the actor and its model). The CPU seconds are those of
the fleet and the processes it waited for (user + system), which a loaded machine does not inflate.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT)]

PER_FOLDER = 1000
CLASS_COUNTS = [0] * 256  # a labelled log's point counts by class id (16 classes, ignored at 255)
CLASS_COUNTS[:16] = [123_456 + 1_000 * i for i in range(16)]
CLASS_COUNTS[255] = 9_876


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _weights(work: Path, network: str) -> Path:
    """Random weights: the nuScenes network, or (``tiny``) the same layers on a 16 x 96 range image,
    about a tenth of its cost a scan. The overhead is the fleet's work around each log, the same for
    either; the tiny network shortens the run."""
    from dataclasses import replace

    from harpnext import Segmenter
    from harpnext.inference.weights_file import save_weights
    from harpnext.presets import NUSCENES

    preset = NUSCENES if network == "full" else replace(NUSCENES, height=16, width=96, interp_width=192)
    seg = Segmenter(preset=preset, device="cpu")
    path = work / "random.safetensors"
    save_weights(seg.model, path, seg.preset)
    return path


def _template(weights: Path) -> object:
    from pipeline.label import LabelOptions

    return LabelOptions(input=Path("-"), output=Path("-"), weights=weights, device="cpu", quiet=True)


def write_done_fleet(root: Path, n: int, weights: Path) -> tuple[Path, Path]:
    """(SRC, OUT): ``n`` empty logs, each with an (empty) output and a done record file."""
    from dataclasses import asdict

    from harpnext.inference.weights_file import file_sha256
    from pipeline.fleet.manifest import Record, record_key, settings_hash
    from pipeline.fleet.resume import output_settings

    src, out = root / "logs", root / "out"
    sha, settings = file_sha256(weights), settings_hash(output_settings(_template(weights), "mcap"))  # type: ignore[arg-type]
    (out / "_harpnext" / "records").mkdir(parents=True)
    review = [[0.5 + i / 100, "/points", 1_700_000_000_000_000_000 + i] for i in range(20)]
    for i in range(n):
        rel = f"g{i // PER_FOLDER:02d}/d{i:05d}.mcap"
        for base in (src, out):
            (base / rel).parent.mkdir(parents=True, exist_ok=True)
            (base / rel).touch()
        st = (src / rel).stat()
        rec = Record(
            input=str(src / rel), rel=rel, size=st.st_size, identity=f"mtime_ns={st.st_mtime_ns}",
            weights_sha256=sha, settings_hash=settings, status="done", attempts=1,
            finished_at=time.time(), output=str(out / rel), scans=2, points=600, seconds=0.2,
            worker="local-0", device="cpu", class_counts=CLASS_COUNTS, review=review,
        )  # fmt: skip
        (out / record_key(rel)).write_text(json.dumps(asdict(rec)))
    return src, out


def driver_child(src: str, out: str, weights: str) -> None:
    """(in a fresh process) ``run_fleet`` over a fleet that is all done; prints its peak RSS as JSON."""
    from pipeline.fleet.run import FleetOptions, run_fleet

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    res = run_fleet(FleetOptions(sources=[src], output=out, workers=1), _template(Path(weights)))  # type: ignore[arg-type]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {"imports_mb": rss0, "peak_mb": peak, "wall_s": time.perf_counter() - t0, "done": res.skipped}
        )
    )


def _driver(src: Path, out: Path, weights: Path) -> dict:
    cmd = [sys.executable, __file__, "--_driver", str(src), str(out), str(weights)]
    proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"the driver run failed: {proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def memory_rows(sizes: list[int], work: Path, weights: Path) -> list[dict]:
    """Peak driver RSS of an all-done fleet of each size: from record files, then from manifest.parquet."""
    rows = []
    for n in sizes:
        src, out = write_done_fleet(work / f"list{n}", n, weights)
        first = _driver(src, out, weights)
        again = _driver(src, out, weights)
        assert first["done"] == again["done"] == n, (first, again)
        rows.append({"logs": n, "records": first, "parquet": again})
        shutil.rmtree(work / f"list{n}")
    return rows


def overhead_row(engine: str, logs: int, src: Path, work: Path, weights: Path) -> dict:
    """One fleet of ``src`` on ``engine`` with one worker: its wall time, label time and overhead per log."""
    out = work / f"out-{engine}"
    cmd = [sys.executable, "-m", "pipeline", "fleet", str(src), "-o", str(out), "-w", str(weights)]
    cmd += ["--device", "cpu", "--workers", "1", "--cpus-per-worker", "1", "-q", "--engine", engine]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True, cwd=ROOT)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"harpnext fleet --engine {engine} failed: {proc.stderr.strip()}")
    run = json.loads((out / "_harpnext" / "report.json").read_text())["run"]
    assert run["labelled_this_run"] == logs, run
    over = run["wall_s"] - run["label_s"]
    return {
        "engine": engine,
        "logs": logs,
        "wall_s": run["wall_s"],
        "label_s": run["label_s"],
        "engine_start_s": run["engine_start_s"],
        "overhead_ms": 1000 * over / logs,
        "overhead_after_start_ms": 1000 * (over - run["engine_start_s"]) / logs,
        # user + system CPU of the fleet and the processes it waited for (its workers; Ray's raylet
        # and the actors under it as far as they were reaped)
        "cpu_s": after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime,
    }


def overhead_rows(a: argparse.Namespace, work: Path, weights: Path) -> list[dict]:
    from bench_label import write_log

    src = work / "small"
    src.mkdir()
    write_log(work / "one.mcap", a.scans, a.points)
    for i in range(a.logs):
        shutil.copyfile(work / "one.mcap", src / f"d{i:05d}.mcap")
    engines = [e for e in a.engines.split(",") if e]
    print_overhead(None)
    rows = []
    for engine in engines:
        rows.append(overhead_row(engine, a.logs, src, work, weights))
        print_overhead(rows[-1])
    return rows


def _table(head: list[str], rows: list[list[str]], *, header: bool = True) -> None:
    """A Markdown table (or, without ``header``, more of its rows), each column as wide as its header."""
    if header:
        print("| " + " | ".join(head) + " |")
        print("|" + "|".join("-" * (len(h) + 2) for h in head) + "|")
    for row in rows:
        print("| " + " | ".join(c.rjust(len(h)) for c, h in zip(row, head, strict=True)) + " |", flush=True)


def print_memory(mem: list[dict]) -> None:
    cpus = os.cpu_count()
    print(f"(a) driver peak RSS: an all-done fleet listed, planned, compacted and reported ({cpus} CPUs)")
    base = max(mem[0]["records"]["peak_mb"], mem[0]["parquet"]["peak_mb"]) if mem else 0.0
    _table(
        ["logs listed", "from record files MB", "from manifest.parquet MB", "growth MB"],
        [
            [
                f"{r['logs']:,}",
                f"{r['records']['peak_mb']:.1f}",
                f"{r['parquet']['peak_mb']:.1f}",
                f"{max(r['records']['peak_mb'], r['parquet']['peak_mb']) - base:+.1f}",
            ]
            for r in mem
        ],
    )


OVERHEAD_HEAD = [
    "engine",
    "logs",
    "wall s",
    "label s",
    "start s",
    "overhead ms/log",
    "without start",
    "CPU s",
]


def print_overhead(row: dict | None) -> None:
    """The overhead table's header (``row`` None), or one of its rows (printed as each fleet ends)."""
    if row is None:
        print(
            "(b) per-log overhead: the fleet's wall time minus the sum of its label times, per log (1 worker)"
        )
        _table(OVERHEAD_HEAD, [])
        return
    cells = [row["engine"], f"{row['logs']:,}"]
    cells += [f"{row[k]:.2f}" for k in ("wall_s", "label_s", "engine_start_s")]
    cells += [f"{row[k]:.1f}" for k in ("overhead_ms", "overhead_after_start_ms", "cpu_s")]
    _table(OVERHEAD_HEAD, [cells], header=False)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--listing", default="100,1000,10000", help="fleet sizes for the RSS rows")
    ap.add_argument("--logs", type=int, default=1000, help="logs of the overhead rows (0: none)")
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--engines", default="local,ray", help="overhead rows: local, ray, or both")
    ap.add_argument("--network", choices=("full", "tiny"), default="full", help="the weights' network size")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="harpnext-bench-fleet-scale-"))
    try:
        weights = _weights(work, a.network)
        mem = memory_rows([int(s) for s in a.listing.split(",") if s], work, weights)
        print_memory(mem)
        over = overhead_rows(a, work, weights) if a.logs else []
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = {"memory": mem, "overhead": over}
    if a.json:
        a.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--_driver":
        driver_child(*sys.argv[2:])
    else:
        main()
