"""Row fill (``harpnext label --row-fill``) on simulated drives with ground truth: one table.

    PYTHONPATH=. python benchmarks/row_fill.py [--seeds 1001] [--sensors hdl32 vlp16] [--scans 20]
                                               [--weights demo] [--precision auto]

For every scan of each drive, the network labels it with row fill off, auto and on, the three
interleaved scan by scan (so the machine's drift falls on all of them alike), each timed in
``Segmenter.predict`` after one untimed warm-up scan per mode and drive. The table gives, per
sensor and mode, mIoU and overall accuracy against the simulator's truth, the virtual points as a
share of the real ones, and the time per scan against ``off``. ``--seeds 1001`` is the held-out
drive of ``benchmarks/loop.py --seed 1`` (1000 + seed).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

MODES = ("off", "auto", "on")


def run(sensor: str, seeds: list[int], scans: int, weights: str, precision: str) -> dict[str, dict]:
    """Per mode: confusion matrix, seconds in predict, real and virtual point counts."""
    from harpnext import Segmenter
    from harpnext.evaluation.metrics import confusion_matrix
    from harpnext.model.row_fill import fill_rows
    from pipeline.synth import Drive

    segs = {m: Segmenter.from_weights(weights, device="cpu", precision=precision, row_fill=m) for m in MODES}
    c = segs["off"].preset.num_classes
    out = {
        m: {"matrix": torch.zeros(c, c, dtype=torch.long), "s": 0.0, "real": 0, "virtual": 0} for m in MODES
    }
    for seed in seeds:
        drive = Drive(seed, scans, sensor)
        for seg in segs.values():  # warm-up: each mode's first shapes build their kernels untimed
            seg.predict([drive.scan(0).points])
        for k in range(scans):
            scan = drive.scan(k)
            pts = torch.from_numpy(np.ascontiguousarray(scan.points, dtype=np.float32))
            for m, seg in segs.items():
                t0 = time.perf_counter()
                labels = seg.predict([scan.points])[0].labels
                out[m]["s"] += time.perf_counter() - t0
                out[m]["matrix"] += confusion_matrix(scan.label, labels, c)
                sizes = torch.tensor([len(pts)])
                out[m]["real"] += len(pts)
                out[m]["virtual"] += int(fill_rows(pts, sizes, seg.preset, m)[1]) - len(pts)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1001])
    ap.add_argument("--sensors", nargs="+", default=["hdl32", "vlp16"])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--weights", default="demo")
    ap.add_argument("--precision", default="auto")
    a = ap.parse_args()
    from harpnext.evaluation.metrics import scores_from_confusion

    print(f"drives: seeds {a.seeds}, {a.scans} scans each, weights {a.weights}, precision {a.precision}")
    print(f"{'sensor':<7} {'row fill':<9} {'mIoU %':>7} {'oAcc %':>7} {'virtual %':>10} {'time vs off':>12}")
    for sensor in a.sensors:
        res = run(sensor, a.seeds, a.scans, a.weights, a.precision)
        for m, r in res.items():
            s = scores_from_confusion(r["matrix"])
            share = 100 * r["virtual"] / max(r["real"], 1)
            ratio = r["s"] / res["off"]["s"]
            print(
                f"{sensor:<7} {m:<9} {100 * (s.miou or 0):>7.2f} {100 * (s.oacc or 0):>7.2f} "
                f"{share:>10.2f} {ratio:>11.2f}x"
            )


if __name__ == "__main__":
    main()
