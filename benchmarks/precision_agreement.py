"""What ``--precision auto`` costs: speed and label agreement with fp32, per precision.

    python benchmarks/precision_agreement.py [--scans 6] [--device auto] [--repeats 2] [--json OUT]

Cases:
1. the bundled demo weights on a simulated drive (``harpnext synth``, hdl32, seed 0): time per scan,
   share of points whose label equals fp32's, and mIoU against the drive's ground truth;
2. the official reference cases (``../shared/reference/{nuscenes,semantickitti}``: the authors'
   code's checkpoint, imported): time per scan and agreement with fp32.
Precisions: fp32 and bf16 on the CPU, plus fp16 on CUDA. Timings are the median of ``--repeats``
runs after one warm-up, in one process, side by side.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harpnext import Segmenter  # noqa: E402 - after the path set-up above
from harpnext.evaluation.metrics import confusion_matrix, scores_from_confusion  # noqa: E402


def _time(seg: Segmenter, scans: list[np.ndarray], repeats: int) -> tuple[float, list[np.ndarray]]:
    seg.predict(scans[:1])  # warm-up
    times, labels = [], []
    for _ in range(repeats):
        if seg.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        labels = [p.labels for p in seg.predict(scans)]
        if seg.device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) / len(scans))
    return statistics.median(times), labels


def _drive(n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    from harpnext.data import ScanDataset
    from pipeline.cli import main

    tmp = Path(tempfile.mkdtemp())
    assert main(["synth", "-n", str(n), "-o", str(tmp / "d.mcap"), "--dataset", str(tmp / "ds"), "-q"]) == 0
    ds = ScanDataset(tmp / "ds", "train")
    pairs = [ds[i] for i in range(len(ds))]
    return [p for p, _ in pairs], [lab for _, lab in pairs]


def _reference(name: str, device: str):
    from harpnext.inference.official_import import convert_official_state, read_official_checkpoint
    from harpnext.model.network import HARPNeXt

    folder = ROOT.parent / "shared" / "reference" / name
    if not folder.is_dir():
        return None
    model = HARPNeXt(name)
    model.load_state_dict(
        convert_official_state(
            read_official_checkpoint(folder / "official_state_dict.pt"), model.state_dict()
        )
    )
    points = np.load(folder / "case.npz")["points"]
    return model, [points]


def run(scans: int, device: str, repeats: int) -> dict:
    dev = torch.device(
        "cuda" if device == "auto" and torch.cuda.is_available() else ("cpu" if device == "auto" else device)
    )
    precisions = ["fp32", "bf16"] + (["fp16"] if dev.type == "cuda" else [])
    from harpnext.inference.precision import resolve_precision

    out: dict = {"device": str(dev), "auto": resolve_precision("auto", dev), "cases": {}}
    points, truth = _drive(scans)
    case: dict = {}
    base = None
    for prec in precisions:
        seg = Segmenter.from_weights("demo", device=dev, precision=prec)
        t, labels = _time(seg, points, repeats)
        pred, gt = np.concatenate(labels), np.concatenate(truth)
        miou = scores_from_confusion(confusion_matrix(gt, pred, seg.preset.num_classes)).miou
        base = pred if base is None else base
        case[prec] = {"s_per_scan": t, "agreement": float((pred == base).mean()), "miou": float(miou)}
    out["cases"][f"demo weights, simulated drive ({scans} scans)"] = case
    for name in ("nuscenes", "semantickitti"):
        ref = _reference(name, device)
        if ref is None:
            continue
        model, pts = ref
        case, base = {}, None
        for prec in precisions:
            seg = Segmenter(name, device=dev, precision=prec, model=model)
            t, labels = _time(seg, pts, repeats)
            base = labels[0] if base is None else base
            case[prec] = {"s_per_scan": t, "agreement": float((labels[0] == base).mean())}
        out["cases"][f"reference case {name}"] = case
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=6)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    result = run(args.scans, args.device, args.repeats)
    print(f"device {result['device']}; --precision auto -> {result['auto']}")
    for name, case in result["cases"].items():
        print(name)
        fp32 = case["fp32"]["s_per_scan"]
        for prec, r in case.items():
            extra = f", mIoU {r['miou']:.1%}" if "miou" in r else ""
            print(
                f"  {prec:5} {r['s_per_scan'] * 1000:8.1f} ms/scan ({fp32 / r['s_per_scan']:.2f}x fp32), "
                f"labels equal to fp32: {r['agreement']:.2%}{extra}"
            )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
