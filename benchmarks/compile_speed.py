"""Side-by-side: ``Segmenter.predict`` eager against ``compile_network=True`` (``--compile``).

    PYTHONPATH=. python benchmarks/compile_speed.py [--preset nuscenes] [--precision fp32 bf16]
                                                     [--reps 6] [--input SCAN.npz] [--threads 2]

Both segmenters hold the same weights (the imported official checkpoint of the reference case when
``../shared/reference/<preset>`` is there, else a fresh network) and get the same scan; after the
compile (timed on its own) they run interleaved (ABAB..., then BABA...), so a loaded machine slows
both alike. Prints a table: compile seconds, median wall ms of each, their ratio with the range
over repetitions, how far the compiled scores and labels are from the eager ones, and each one's
label agreement with eager fp32.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

REFERENCE = Path(__file__).resolve().parents[1] / "../shared/reference"


def _segmenters(preset: str, precision: str):
    from harpnext import Segmenter
    from harpnext.inference.official_import import convert_official_state, read_official_checkpoint
    from harpnext.model.network import HARPNeXt

    model = HARPNeXt(preset).eval()
    official = REFERENCE / preset / "official_state_dict.pt"
    if official.is_file():
        model.load_state_dict(convert_official_state(read_official_checkpoint(official), model.state_dict()))
    eager = Segmenter(preset, device="cpu", precision=precision, model=model)
    compiled = Segmenter(preset, device="cpu", precision=precision, model=model, compile_network=True)
    return eager, compiled


def _agree(a: np.ndarray, b: np.ndarray) -> str:
    return f"{(a == b).mean() * 100:.2f} %"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="nuscenes")
    ap.add_argument("--precision", nargs="+", default=["fp32", "bf16"])
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--input", type=Path, help="an .npz with 'points' (default: the reference case)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from harpnext.inference.allocator import retain_freed_memory

    retain_freed_memory()  # as the harpnext command line does (harpnext/inference/allocator.py)
    case = args.input or REFERENCE / args.preset / "case.npz"
    if case.is_file():
        points = np.load(case)["points"].astype(np.float32)
    else:
        from harpnext.bench.scangen import generate_scan

        points = generate_scan(args.preset, seed=0)
    rows = []
    fp32_labels = _segmenters(args.preset, "fp32")[0].predict([points])[0].labels
    for precision in args.precision:
        eager, compiled = _segmenters(args.preset, precision)
        t0 = time.perf_counter()
        first = compiled.predict([points])[0]
        compile_s = time.perf_counter() - t0
        ref = eager.predict([points])[0]
        walls: list[list[float]] = [[], []]
        for r in range(args.reps):
            for which in (0, 1) if r % 2 == 0 else (1, 0):
                seg = (eager, compiled)[which]
                t0 = time.perf_counter()
                seg.predict([points])
                walls[which].append(time.perf_counter() - t0)
        ratios = [a / b for a, b in zip(walls[0], walls[1], strict=True)]
        rows.append(
            (
                precision,
                f"{compile_s:.1f}",
                f"{np.median(walls[0]) * 1e3:.0f}",
                f"{np.median(walls[1]) * 1e3:.0f}",
                f"{np.median(walls[0]) / np.median(walls[1]):.2f}x ({min(ratios):.2f}-{max(ratios):.2f})",
                f"{np.abs(first.scores - ref.scores).max():.1e}",
                f"{(first.labels == ref.labels).mean() * 100:.3f} %",
                f"{_agree(ref.labels, fp32_labels)} / {_agree(first.labels, fp32_labels)}",
            )
        )
    head = ("precision", "compile s", "eager ms", "compiled ms", "eager/compiled")
    head += ("max abs score diff", "labels agree", "agree with eager fp32: eager / compiled")
    print(f"{args.preset}, {len(points):,} points, {args.threads} threads, {args.reps} reps")
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
