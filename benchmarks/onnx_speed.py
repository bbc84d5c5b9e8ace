"""onnxruntime on our exported graph against our own CPU inference, side by side in one process.

    PYTHONPATH=. python benchmarks/onnx_speed.py [--weights W.safetensors] [--input case.npz]
                                                 [--points 30000] [--threads 2] [--reps 6]

Exports the network with ``harpnext.inference.onnx_export.export_onnx`` (pre-processing inside the
graph), opens it with onnxruntime's CPU provider (``--threads`` intra-op threads, one inter-op
thread) and times ``InferenceSession.run`` interleaved with ``Segmenter.logits`` (fp32, the same
thread count) on the same scan: ABAB..., so a loaded machine slows both alike. Both include their
pre-processing. Prints each side's median wall time, the ratio per repetition and the logits'
largest difference relative to their largest magnitude. ``--input`` takes an ``.npz`` with a
``points`` (N, 4+) array, e.g. ``shared/reference/nuscenes/case.npz``; without it a synthetic scan
of ``--points`` points is used. Without ``--weights`` a fresh random nuScenes network is used.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--input", type=Path, help=".npz with a points array (N, 4+)")
    ap.add_argument("--points", type=int, default=30_000, help="synthetic scan size without --input")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=6)
    args = ap.parse_args(argv)

    import onnxruntime as ort

    from harpnext import HARPNeXt, Segmenter
    from harpnext.bench.scangen import generate_scan
    from harpnext.inference.allocator import retain_freed_memory
    from harpnext.inference.onnx_export import export_onnx

    retain_freed_memory()  # as the harpnext command line does
    torch.set_num_threads(args.threads)
    if args.weights is not None:
        seg = Segmenter.from_weights(args.weights, device="cpu", precision="fp32")
    else:
        torch.manual_seed(0)
        model = HARPNeXt("nuscenes").eval()
        seg = Segmenter(model.preset, device="cpu", precision="fp32", model=model)
    if args.input is not None:
        points = np.load(args.input)["points"][:, :4].astype(np.float32)
    else:
        points = generate_scan(seg.preset, num_points=args.points, seed=0)
    keep = np.isfinite(points[:, :3]).all(1) & (np.abs(points[:, :3]).sum(1) > 0)
    points = np.ascontiguousarray(points[keep])  # what the graph expects (see onnx_export)

    path = Path(tempfile.mkdtemp(prefix="onnx-speed-")) / "model.onnx"
    t0 = time.perf_counter()
    export_onnx(seg.model, path)
    export_s = time.perf_counter() - t0
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    sess = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def ours() -> np.ndarray:
        return seg.logits(points)

    def theirs() -> np.ndarray:
        return sess.run(["logits"], {"points": points})[0]

    a, b = ours(), theirs()  # warm-up, and the agreement
    rel = float(np.abs(a - b).max() / np.abs(a).max())
    times: dict[str, list[float]] = {"ours": [], "onnxruntime": []}
    for rep in range(args.reps):
        order = (("ours", ours), ("onnxruntime", theirs))
        for name, fn in order if rep % 2 == 0 else order[::-1]:
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    per_rep = [t / o for o, t in zip(times["ours"], times["onnxruntime"], strict=True)]
    fig = {
        "points": len(points),
        "threads": args.threads,
        "onnxruntime": ort.__version__,
        "export_s": export_s,
        "ours_ms": 1000 * statistics.median(times["ours"]),
        "onnxruntime_ms": 1000 * statistics.median(times["onnxruntime"]),
        "onnxruntime_over_ours": [round(r, 3) for r in per_rep],
        "max_rel_logit_diff": rel,
    }
    print(
        f"{len(points):,} points, {args.threads} threads, {args.reps} interleaved repetitions, "
        f"onnxruntime {ort.__version__} (export {export_s:.1f} s)"
    )
    print(f"{'':<14}{'median ms':>10}")
    print(f"{'ours (fp32)':<14}{fig['ours_ms']:>10.1f}")
    print(f"{'onnxruntime':<14}{fig['onnxruntime_ms']:>10.1f}")
    print(
        f"onnxruntime / ours = {statistics.median(per_rep):.2f} "
        f"(per repetition {min(per_rep):.2f}-{max(per_rep):.2f}); "
        f"logits differ by {rel:.1e} of their largest magnitude"
    )
    return fig


if __name__ == "__main__":
    main()
