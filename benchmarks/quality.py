"""Label quality of the offline modes on simulated drives with ground truth: one table.

    PYTHONPATH=. python benchmarks/quality.py [--seeds 1 2] [--sensors hdl32 vlp16] [--scans 36]
                                              [--tta 4] [--temporal 4] [--precision bf16] [--shared]
                                              [--row-fill auto|on|off]
                                              [--rows plain tta temporal both registration two-sided]

Rows: plain (one pass per scan, what ``harpnext label`` does), ``--tta N``, ``--temporal K`` (true
poses of the simulator), both, and ``--temporal K`` with poses from KISS-ICP registration (as for a
log without /tf; needs the ``registration`` extra), and ``--temporal K`` with movable votes counted
only where the scan as far the other way agrees (``two-sided``: ``movable_agreed`` of
``harpnext.fusion.fuse_votes``). Each row runs in its own process over the same drives, streaming
scan by scan as the label job does, so its peak RSS is its own; the table gives mIoU, mIoU of the
points beyond 30 m, mIoU of the movable classes and the worst movable class's change against plain,
wall time of the labelling (simulation left out) against plain, peak RSS; a second table gives
each movable class's IoU under plain and its change in each mode.

``--shared`` runs plain and the temporal rows in one process and tta and both in another (the fused rows
then reuse the network pass of their unfused row: their wall time is that pass plus the fusion,
their RSS the process's, an upper bound for the unfused row). It halves the network work on a
busy machine. Timings on a shared CPU are noisy; compare rows of one run only.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from pipeline.synth import SimScan

FAR_M = 30.0


@dataclass
class ModeResult:
    """Confusion matrices and costs of one mode over all drives."""

    matrix: np.ndarray
    far: np.ndarray
    seconds: float = 0.0
    rss_mb: float = 0.0
    extra: dict = field(default_factory=dict)


def _confusion(truth: np.ndarray, labels: np.ndarray, c: int) -> np.ndarray:
    keep = (truth < c) & (labels < c)
    return np.bincount(truth[keep] * c + labels[keep], minlength=c * c).reshape(c, c)


def _labels(probs: torch.Tensor, valid: torch.Tensor) -> np.ndarray:
    out = probs.argmax(dim=1).to(torch.uint8)
    out[~valid] = 255
    return out.cpu().numpy()


class Scorer:
    """Accumulates one mode's confusion (all points and points beyond ``FAR_M``)."""

    def __init__(self, c: int):
        self.c = c
        self.result = ModeResult(np.zeros((c, c), np.int64), np.zeros((c, c), np.int64))

    def add(self, truth: np.ndarray, far: np.ndarray, labels: np.ndarray) -> None:
        self.result.matrix += _confusion(truth, labels, self.c)
        self.result.far += _confusion(truth[far], labels[far], self.c)


#: mode -> (views: 1 or --tta N, poses: None (no fusion), "true" (the simulator's) or "registration")
MODES = {
    "plain": (False, None),
    "tta": (True, None),
    "temporal": (False, "true"),
    "both": (True, "true"),
    "registration": (False, "registration"),
    "two-sided": (False, "true"),
}
#: modes whose movable votes count only where the scan as far the other way agrees (``movable_agreed``)
TWO_SIDED = {"two-sided"}


class _Fused:
    """One fused mode over one drive: its window, its pose source and the truth of waiting scans."""

    def __init__(
        self, offsets: tuple[int, ...], labelset: str, poses: str, max_range: float, agreed: bool = True
    ):
        from harpnext.fusion import TemporalFusion, flat_mask, movable_mask
        from harpnext.fusion.registration import ScanOdometry

        self.window = TemporalFusion(
            offsets, movable_mask(labelset), movable_agreed=agreed, flat=flat_mask(labelset)
        )
        self.odometry = ScanOdometry(max_range=max_range) if poses == "registration" else None
        self.truth: dict[Hashable, tuple[np.ndarray, np.ndarray]] = {}
        self.seconds = 0.0

    def push(
        self, scan: SimScan, probs: torch.Tensor, valid: torch.Tensor, far: np.ndarray, last: bool
    ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        from harpnext.fusion import ScanVotes

        k, points = scan.index, scan.points
        self.truth[k] = (scan.label, far)
        t0 = time.perf_counter()
        pose = scan.sensor_pose if self.odometry is None else self.odometry.pose(points[:, :3])
        done = self.window.push(ScanVotes(k, torch.as_tensor(points[:, :3]), probs, valid, pose))
        done += self.window.finish() if last else []
        self.seconds += time.perf_counter() - t0
        return [(*self.truth.pop(out.key), _labels(out.probs, out.valid)) for out in done]


def run_worker(args: argparse.Namespace, modes: list[str]) -> dict[str, ModeResult]:
    """Label every drive in the modes given (sharing one network pass); results by mode."""
    from harpnext.fusion import neighbour_offsets
    from harpnext.inference.segmenter import Segmenter
    from harpnext.inference.tta import AugmentedSegmenter
    from pipeline.synth import Drive

    seg = Segmenter.from_weights("demo", device="cpu", precision=args.precision, row_fill=args.row_fill)
    aug = AugmentedSegmenter(seg, args.tta if any(MODES[m][0] for m in modes) else 1)
    scorers = {m: Scorer(seg.preset.num_classes) for m in modes}
    network_s, fusion_s = 0.0, dict.fromkeys(modes, 0.0)
    for sensor in args.sensors:
        for seed in args.seeds:
            drive = Drive(seed, args.scans, sensor)
            offsets = neighbour_offsets(args.temporal, drive.sensor.period)
            fused = {
                m: _Fused(offsets, seg.preset.labelset, poses, drive.sensor.max_range, m in TWO_SIDED)
                for m in modes
                if (poses := MODES[m][1]) is not None
            }
            for k in range(args.scans):
                scan = drive.scan(k)
                t0 = time.perf_counter()
                probs, valid = aug.probabilities(scan.points)
                network_s += time.perf_counter() - t0
                far = np.linalg.norm(scan.points[:, :3], axis=1) > FAR_M
                for m in modes:
                    if m not in fused:
                        scorers[m].add(scan.label, far, _labels(probs, valid))
                for m, f in fused.items():
                    for truth, far_k, labels in f.push(scan, probs, valid, far, k == args.scans - 1):
                        scorers[m].add(truth, far_k, labels)
            for m, f in fused.items():
                fusion_s[m] += f.seconds
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for m, s in scorers.items():
        s.result.seconds = network_s + fusion_s[m]
        s.result.rss_mb = rss
    return {m: s.result for m, s in scorers.items()}


def _miou(m: np.ndarray, classes: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    tp = np.diag(m).astype(float)
    union = m.sum(0) + m.sum(1) - tp
    iou = np.where(union > 0, tp / np.maximum(union, 1), np.nan)
    sel = iou if classes is None else iou[classes]
    return float(np.nanmean(sel) * 100) if np.isfinite(sel).any() else float("nan"), iou * 100


def format_table(results: dict[str, ModeResult], movable: np.ndarray) -> str:
    """One row per mode; gains against plain in brackets."""
    base = results["plain"]
    b_all, b_iou = _miou(base.matrix)
    b_far, _ = _miou(base.far)
    b_mov, _ = _miou(base.matrix, movable)
    lines = [
        f"{'mode':<22}{'mIoU':>14}{'mIoU >30 m':>16}{'movable mIoU':>16}{'worst movable':>15}"
        f"{'wall':>8}{'peak RSS':>11}"
    ]
    for name, r in results.items():
        a, iou = _miou(r.matrix)
        far, _ = _miou(r.far)
        mov, _ = _miou(r.matrix, movable)
        delta = (iou - b_iou)[movable]
        worst = float(np.nanmin(delta)) if np.isfinite(delta).any() else float("nan")
        lines.append(
            f"{name:<22}{a:>7.2f} ({a - b_all:+.2f}){far:>8.2f} ({far - b_far:+.2f})"
            f"{mov:>8.2f} ({mov - b_mov:+.2f}){worst:>+15.2f}{r.seconds / base.seconds:>7.2f}x"
            f"{r.rss_mb:>8.0f} MB"
        )
    return "\n".join(lines)


def format_classes(results: dict[str, ModeResult], names: list[str], movable: np.ndarray) -> str:
    """IoU of each movable class under plain and its change in every other mode (which class a row loses)."""
    _, b_iou = _miou(results["plain"].matrix)
    cols = [i for i in np.flatnonzero(movable) if np.isfinite(b_iou[i])]
    lines = [f"{'movable class IoU':<22}" + "".join(f"{names[i][:12]:>13}" for i in cols)]
    for name, r in results.items():
        _, iou = _miou(r.matrix)
        cells = [b_iou[i] if name == "plain" else iou[i] - b_iou[i] for i in cols]
        fmt = "{:>13.2f}" if name == "plain" else "{:>+13.2f}"
        lines.append(f"{name:<22}" + "".join(fmt.format(v) for v in cells))
    return "\n".join(lines)


def _spawn(args: argparse.Namespace, modes: list[str]) -> dict[str, ModeResult]:
    """Run ``modes`` in a fresh process (its own peak RSS); a failed worker's stderr ends the run."""
    cmd = [sys.executable, __file__, "--worker", ",".join(modes), *_passthrough(args)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"worker {','.join(modes)} failed:\n{done.stderr.strip()[-2000:]}")
    print(f"{','.join(modes)}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    raw = json.loads(done.stdout.strip().splitlines()[-1])
    return {
        m: ModeResult(np.array(v["matrix"]), np.array(v["far"]), v["seconds"], v["rss_mb"])
        for m, v in raw.items()
    }


def _passthrough(args: argparse.Namespace) -> list[str]:
    return [
        "--seeds",
        *map(str, args.seeds),
        "--sensors",
        *args.sensors,
        "--scans",
        str(args.scans),
        "--tta",
        str(args.tta),
        "--temporal",
        str(args.temporal),
        "--precision",
        args.precision,
        "--row-fill",
        args.row_fill,
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--sensors", nargs="+", default=["hdl32", "vlp16"])
    p.add_argument("--scans", type=int, default=36)
    p.add_argument("--tta", type=int, default=4)
    p.add_argument("--temporal", type=int, default=4)
    p.add_argument("--precision", default="bf16")
    p.add_argument("--row-fill", default="auto", help="auto, on or off, as harpnext label --row-fill")
    p.add_argument("--shared", action="store_true", help="fused rows reuse their unfused row's pass")
    p.add_argument(
        "--rows", nargs="+", choices=list(MODES), default=list(MODES), help="modes to run (plain always runs)"
    )
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    torch.manual_seed(0)
    if args.worker:
        res = run_worker(args, args.worker.split(","))
        print(
            json.dumps(
                {m: {**vars(r), "matrix": r.matrix.tolist(), "far": r.far.tolist()} for m, r in res.items()}
            )
        )
        return
    rows = ["plain", *[m for m in args.rows if m != "plain"]]
    if args.shared:
        groups = [
            [m for m in g if m in rows]
            for g in (("plain", "temporal", "registration", "two-sided"), ("tta", "both"))
        ]
    else:
        groups = [[m] for m in rows]
    groups = [g for g in groups if g]
    results: dict[str, ModeResult] = {}
    for g in groups:
        results.update(_spawn(args, g))
    from harpnext.data.labelsets import get_labelset
    from harpnext.fusion import movable_mask

    names = {
        "plain": "plain",
        "tta": f"--tta {args.tta}",
        "temporal": f"--temporal {args.temporal}",
        "both": f"--tta {args.tta} --temporal {args.temporal}",
        "registration": f"--temporal {args.temporal}, no /tf",
        "two-sided": f"--temporal {args.temporal}, movable votes agreed",
    }
    named = {names[m]: results[m] for m in MODES if m in results}
    print(
        f"drives: seeds {args.seeds} x sensors {args.sensors}, {args.scans} scans each, "
        f"demo weights, {args.precision} on the CPU, row fill {args.row_fill}"
        f"{', shared passes' if args.shared else ''}"
    )
    movable = movable_mask("nuscenes16").numpy()
    print(format_table(named, movable))
    print(format_classes(named, list(get_labelset("nuscenes16").class_names), movable))


if __name__ == "__main__":
    main()
