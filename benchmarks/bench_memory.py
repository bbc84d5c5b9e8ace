"""Memory benchmark of ``harpnext label``: peak memory against log length, per precision and format.

    python benchmarks/bench_memory.py [--scans 10,100,1000] [--points 34000] [--vary 0.1] [--seed 0]
                                      [--precisions fp32,bf16,fp16] [--formats mcap,parquet]
                                      [--batch-size 4] [--device auto] [--no-ladder] [--quick]
                                      [--json OUT]

Writes one synthetic ROS 2 MCAP per log length (PointCloud2 scans whose point counts are drawn
from ``points * (1 +- vary)``, so nearly every scan has a point count of its own; every log is
drawn from the same ``--seed``, so a shorter log is the first scans of a longer one), then labels
each log in each precision and output format in a fresh subprocess, so each peak is its own, and
prints a table: peak RSS (``ru_maxrss``), on CUDA ``torch.cuda.max_memory_allocated``, and the
largest scan's size on the shape ladder (the network's buffers follow it, so a longer log whose
extra scans include a larger one may peak higher for that reason alone).
Flat memory means the longest log's peak is within 10 % of the second longest's. Two jobs'
peaks also differ by the run (thread timing decides where in glibc's heap the network's blocks
land: tens of MiB), so each job also reports its peak so far after each shorter log's number of
scans (``VmHWM``), which compares lengths within one process.
``--no-ladder`` runs the same jobs with the Segmenter's shape ladder off (for comparison).
``--quick``: 10 and 40 scans of 6,000 points, fp32 and bf16, MCAP only (explicit options win).
Without ``--weights`` a fresh random network is used (memory does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_label import write_log  # the benchmarks folder is not a package

CHILD = """
import json, resource, sys
from pathlib import Path
import torch
from harpnext import Segmenter
from harpnext.inference.allocator import retain_freed_memory
from harpnext.model.preprocess import ladder_size
from pipeline.label import LabelOptions, run_label
import pipeline.label.writing as writing
retain_freed_memory()  # as the harpnext command line does
log, out, weights, device, precision, batch, ladder, marks = sys.argv[1:9]
marks, peak_at, largest = {int(m) for m in marks.split(",")}, {}, [0]
def hwm_mib():
    return next(int(l.split()[1]) / 1024 for l in open("/proc/self/status") if l.startswith("VmHWM"))
write_scan = writing._Writer._write_scan
def counted(self, it, pred):  # the peak so far after each mark's number of scans
    write_scan(self, it, pred)
    largest[0] = max(largest[0], int(pred.labels.shape[0]))
    if self.summary.scans in marks and sys.platform.startswith("linux"):
        peak_at[self.summary.scans] = hwm_mib()
writing._Writer._write_scan = counted
seg = Segmenter.from_weights(Path(weights), device=device, precision=precision, shape_ladder=ladder == "1")
o = LabelOptions(input=Path(log), output=Path(out), weights=Path(weights), device=device, precision=precision,
                 batch_size=int(batch), overwrite=True, quiet=True)
s = run_label(o, segmenter=seg)
cuda = torch.cuda.max_memory_allocated() / 2**20 if seg.device.type == "cuda" else None
print(json.dumps({"scans": s.scans, "points": s.points, "wall_s": s.wall_s, "device": str(seg.device),
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "cuda_max_allocated_mib": cuda, "peak_at": peak_at,
                  "largest_scan_rows": ladder_size(largest[0]) if ladder == "1" else largest[0]}))
"""


def run_job(
    log: Path,
    out: Path,
    weights: Path,
    device: str,
    precision: str,
    batch: int,
    ladder: bool,
    marks: tuple[int, ...] = (),
) -> dict:
    """One labelling job in a fresh Python process; its peak RSS and CUDA peak, and in ``peak_at``
    its peak RSS so far after each of ``marks`` scans (Linux: ``VmHWM``)."""
    args = [str(log), str(out), str(weights), device, precision, str(batch), "1" if ladder else "0"]
    args.append(",".join(str(m) for m in marks) or "0")
    res = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"job failed ({log.name}, {precision}): {res.stderr.strip()[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", help="comma-separated log lengths (10,100,1000)")
    ap.add_argument("--points", type=int, help="mean points per scan (34,000: nuScenes-sized)")
    ap.add_argument("--vary", type=float, default=0.1, help="point counts drawn from points * (1 +- vary)")
    ap.add_argument("--seed", type=int, default=0, help="the scans' seed, the same for every log length")
    ap.add_argument("--precisions", help="fp32,bf16,fp16")
    ap.add_argument("--formats", help="mcap,parquet")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--no-ladder", action="store_true", help="turn the Segmenter's shape ladder off")
    ap.add_argument(
        "--quick", action="store_true", help="defaults 10 and 40 scans of 6,000 points, fp32+bf16, MCAP"
    )
    ap.add_argument("--workdir", type=Path)
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    quick = ("10,40", 6_000, "fp32,bf16", "mcap")
    full = ("10,100,1000", 34_000, "fp32,bf16,fp16", "mcap,parquet")
    for name, q, f in zip(("scans", "points", "precisions", "formats"), quick, full, strict=True):
        if getattr(args, name) is None:  # an explicit option wins over --quick
            setattr(args, name, q if args.quick else f)
    lengths = [int(s) for s in args.scans.split(",")]
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.weights is None:
        from harpnext import Segmenter
        from harpnext.inference.weights_file import save_weights

        args.weights = work / "random.safetensors"
        fresh = Segmenter("nuscenes", device="cpu")
        save_weights(fresh.model, args.weights, fresh.preset)
    logs = {}
    for n in lengths:
        logs[n] = work / f"log{n}.mcap"
        write_log(logs[n], n, args.points, seed=args.seed, vary=args.vary)
    rows = []
    head = f"{'precision':<10}{'format':<9}{'scans':>7}{'points':>12}{'wall s':>9}"
    print(f"{head}{'peak RSS MiB':>14}{'CUDA MiB':>10}{'largest scan':>14}")
    for precision in args.precisions.split(","):
        for fmt in args.formats.split(","):
            for n in lengths:
                out = work / f"out{n}-{precision}.{fmt}"
                marks = tuple(m for m in lengths if m <= n)
                job = run_job(
                    logs[n],
                    out,
                    args.weights,
                    args.device,
                    precision,
                    args.batch_size,
                    not args.no_ladder,
                    marks,
                )
                out.unlink(missing_ok=True)
                row = {"precision": precision, "format": fmt, "ladder": not args.no_ladder, **job}
                rows.append(row)
                peak = job["cuda_max_allocated_mib"]
                cuda = "-" if peak is None else f"{peak:.0f}"
                print(
                    f"{precision:<10}{fmt:<9}{job['scans']:>7}{job['points']:>12,}{job['wall_s']:>9.1f}"
                    f"{job['peak_rss_mib']:>14.0f}{cuda:>10}{job['largest_scan_rows']:>14,}",
                    flush=True,
                )
            if len(lengths) >= 2:
                last, prev = rows[-1]["peak_rss_mib"], rows[-2]["peak_rss_mib"]
                print(f"  {precision} {fmt}: peak {lengths[-1]} / {lengths[-2]} scans = {last / prev:.3f}")
                at = {int(k): v for k, v in rows[-1]["peak_at"].items()}
                if at:  # within the longest job: no second process, no second log
                    marks_text = ", ".join(f"{at[m]:.0f} MiB after {m}" for m in sorted(at))
                    print(f"  {precision} {fmt}: the {lengths[-1]}-scan job's peak so far: {marks_text}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
