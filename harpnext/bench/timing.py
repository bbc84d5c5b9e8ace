"""Timing of pre-processing and inference in the paper's Table I form, with honest speed figures.

Besides milliseconds (which are noise on a shared machine), it measures the machine's fp32 matrix
product rate in the same run and reports the network's achieved rate (2 x MACs / inference time)
as a fraction of it, and the ratio of the classical CPU pre-processing to ours.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from harpnext.bench.classical import classical_preprocess
from harpnext.bench.scangen import generate_scan
from harpnext.errors import InputError
from harpnext.inference.segmenter import PRECISIONS, resolve_device
from harpnext.model.bn_folding import fold_batchnorm
from harpnext.model.inference_path import plain_ops
from harpnext.model.network import HARPNeXt, count_parameters
from harpnext.model.preprocess import preprocess
from harpnext.model.projection import point_depth
from harpnext.presets import Preset, get_preset


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _stats(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=np.float64)
    return {
        "median": round(float(np.median(arr)), 3),
        "p90": round(float(np.percentile(arr, 90)), 3),
    }


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _reset_peak_rss() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def matmul_gflops(device: torch.device, n: int = 2048, repeat: int = 5) -> float:
    """The device's fp32 matrix-product rate in GFLOP/s (median of ``repeat`` products)."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    a @ b
    _sync(device)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        a @ b
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / float(np.median(times)) / 1e9


def count_macs(model: HARPNeXt, points: torch.Tensor, preset: Preset) -> int:
    """Multiply-accumulates of one inference forward pass, counted by torch's FLOP counter.

    Counted on the plain layers (``plain_ops``): the CPU fast paths run other kernels (a fused
    oneDNN linear the counter does not know, a Winograd convolution with fewer products), and the
    figure is the network's, the same on every device.
    """
    batch = preprocess(points, [points.shape[0]], preset)
    with FlopCounterMode(display=False) as counter, torch.inference_mode(), plain_ops():
        model(batch, with_aux=False)
    return int(counter.get_total_flops() // 2)


def load_scans(path: str | Path, preset: Preset) -> list[np.ndarray]:
    """Scans from a file: .bin (4 or 5 float32 per point), .npy (N, >=4) or .npz with ``points``.

    Points the Segmenter would leave out (non-finite, zero depth) are dropped, since the timed path
    feeds pre-processing directly; ``InputError`` for a file that holds no usable scan.
    """
    path = Path(path)
    try:
        if path.suffix in (".npz", ".npy"):
            loaded = np.load(path, allow_pickle=False)
            if path.suffix == ".npz":
                if "points" not in loaded:
                    raise InputError(f"{path}: an .npz without a 'points' array")
                loaded = loaded["points"]
            points = np.asarray(loaded)
        else:
            raw = np.fromfile(path, dtype=np.float32)
            width = 5 if preset.name == "nuscenes" and raw.size % 5 == 0 else 4
            if raw.size % width:
                raise InputError(f"{path}: {raw.size * 4} bytes is not a whole number of 4-float32 points")
            points = raw.reshape(-1, width)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable scan file ({exc})") from None
    if points.ndim != 2 or points.shape[1] < 4 or not np.issubdtype(points.dtype, np.number):
        shape = f"{points.shape} {points.dtype}"
        raise InputError(f"{path}: points must be an (N, >=4) numeric array, not {shape}")
    points = points[:, :4].astype(np.float32)
    depth = point_depth(torch.from_numpy(points[:, :3])).numpy()  # float32, as the Segmenter has it
    keep = np.isfinite(points).all(axis=1) & (depth > 0) & np.isfinite(depth)
    if not keep.any():
        raise InputError(f"{path}: no finite point with non-zero depth")
    return [np.ascontiguousarray(points[keep])]


def _batches(scans: list[np.ndarray], batch_size: int, count: int) -> list[list[np.ndarray]]:
    """``count`` batches of ``batch_size`` scans, cycling through ``scans``."""
    return [[scans[(i * batch_size + j) % len(scans)] for j in range(batch_size)] for i in range(count)]


def _time_ours(
    model: torch.nn.Module,
    batches: list[list[np.ndarray]],
    preset: Preset,
    device: torch.device,
    warmup: int,
) -> tuple[list[float], list[float], list[np.ndarray]]:
    """Per batch: upload + device pre-processing, then inference (forward + argmax), in ms.

    ``model`` is the folded inference copy in the precision timed (as the Segmenter runs it)."""
    pre: list[float] = []
    inf: list[float] = []
    labels: list[np.ndarray] = []
    for i, scans in enumerate(batches):
        host = torch.from_numpy(np.concatenate(scans) if len(scans) > 1 else scans[0])
        if device.type == "cuda":
            host = host.pin_memory()
        _sync(device)
        t0 = time.perf_counter()
        points = host.to(device, non_blocking=True)
        batch = preprocess(points, [len(s) for s in scans], preset)
        _sync(device)
        t1 = time.perf_counter()
        with torch.inference_mode():
            pred = model(batch, with_aux=False)["logits"].argmax(dim=1)
        _sync(device)
        t2 = time.perf_counter()
        if i >= warmup:
            pre.append((t1 - t0) * 1e3)
            inf.append((t2 - t1) * 1e3)
            labels.append(pred.cpu().numpy())
    return pre, inf, labels


def _time_classical(
    batches: list[list[np.ndarray]], preset: Preset, device: torch.device, warmup: int
) -> list[float]:
    times: list[float] = []
    for i, scans in enumerate(batches):
        _sync(device)
        t0 = time.perf_counter()
        moved = [
            torch.from_numpy(v).to(device)
            for scan in scans
            for v in classical_preprocess(scan, preset).values()
        ]
        _sync(device)
        if i >= warmup:
            times.append((time.perf_counter() - t0) * 1e3)
        del moved
    return times


def _time_ours_with_memory(
    model: torch.nn.Module,
    batches: list[list[np.ndarray]],
    preset: Preset,
    device: torch.device,
    warmup: int,
) -> tuple[list[float], list[float], list[np.ndarray], float]:
    """:func:`_time_ours`, plus the peak memory it added in MB (CUDA allocator, else process RSS)."""
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
    else:
        _reset_peak_rss()
        base = _rss_kb("VmRSS")
    pre, inf, labels = _time_ours(model, batches, preset, device, warmup)
    if device.type == "cuda":
        peak_mb = (torch.cuda.max_memory_allocated(device) - base) / 2**20
    else:
        peak_mb = max(_rss_kb("VmHWM") - base, 0) / 1024
    return pre, inf, labels, peak_mb


def _versus_fp32(
    unfolded: HARPNeXt,
    sequence: list[list[np.ndarray]],
    preset: Preset,
    device: torch.device,
    warmup: int,
    timed: tuple[list[float], list[np.ndarray]],
) -> dict[str, Any]:
    """The fp32 inference times of the same batches, and the speed-up and label agreement of the
    precision ``timed`` (its inference times and labels) against them."""
    inf, labels = timed
    _, inf32, labels32 = _time_ours(fold_batchnorm(unfolded), sequence, preset, device, warmup)
    agree = np.concatenate([a == b for a, b in zip(labels, labels32, strict=False)]).mean()
    return {
        "fp32_inference_ms": _stats(inf32),
        "speedup_vs_fp32": round(float(np.median(inf32) / np.median(inf)), 2),
        "label_agreement_vs_fp32": round(float(agree), 4),
    }


def _speed_figures(
    pre: list[float], inf: list[float], classical: list[float], macs: int, batch_size: int, rate: float
) -> dict[str, Any]:
    """Times (median, p90), throughput and achieved rate of one run, in :func:`run_benchmark`'s keys."""
    total = [a + b for a, b in zip(pre, inf, strict=False)]
    inference = _stats(inf)
    achieved = 2 * macs * batch_size / (inference["median"] / 1e3) / 1e9
    return {
        "scans_per_s": round(batch_size * 1e3 / float(np.median(total)), 2),
        "preprocess_ms": _stats(pre),
        "inference_ms": inference,
        "total_ms": _stats(total),
        "classical_preprocess_ms": _stats(classical),
        "preprocess_speedup": round(float(np.median(classical) / np.median(pre)), 2),
        "matmul_gflops": round(rate, 1),
        "achieved_gflops": round(achieved, 1),
        "achieved_fraction": round(achieved / rate, 3),
    }


#: the keys of a :func:`run_benchmark` result, in order (the JSON output keeps it)
_RESULT_KEYS = (
    "preset",
    "device",
    "precision",
    "threads",
    "scans",
    "batch_size",
    "scans_per_s",
    "points_per_scan",
    "params",
    "macs",
    "preprocess_ms",
    "inference_ms",
    "total_ms",
    "peak_memory_mb",
    "classical_preprocess_ms",
    "preprocess_speedup",
    "matmul_gflops",
    "achieved_gflops",
    "achieved_fraction",
)


def run_benchmark(
    preset: Preset | str = "nuscenes",
    device: str = "auto",
    precision: str = "fp32",
    num_scans: int = 20,
    warmup: int = 3,
    scans: list[np.ndarray] | None = None,
    model: HARPNeXt | None = None,
    batch_size: int = 1,
) -> dict:
    """Benchmark one preset on one device; returns the figures as a JSON-ready dict.

    With ``batch_size`` > 1 every timed step is one call on that many scans (times are per call;
    ``scans_per_s`` is the throughput)."""
    preset = get_preset(preset)
    dev = resolve_device(device)
    unfolded = (model or HARPNeXt(preset)).to(dev).eval()
    params = count_parameters(unfolded)
    folded = fold_batchnorm(unfolded, PRECISIONS[precision])  # what the Segmenter runs
    if scans is None:
        scans = [generate_scan(preset, seed=i) for i in range(num_scans)]
    sequence = _batches(scans, batch_size, warmup + num_scans)
    # the network's MACs, the same in any precision: counted on an fp32 fold (plain bf16/fp16 ops are
    # emulated, many times slower, on CPUs without them)
    counted = folded if precision == "fp32" else fold_batchnorm(unfolded, torch.float32)
    macs = count_macs(counted, torch.from_numpy(sequence[0][0]).to(dev), preset)
    rate = matmul_gflops(dev)
    pre, inf, labels, peak_mb = _time_ours_with_memory(folded, sequence, preset, dev, warmup)
    classical = _time_classical(sequence, preset, dev, warmup)
    figures = {
        **_speed_figures(pre, inf, classical, macs, batch_size, rate),
        "preset": preset.name,
        "device": str(dev) if dev.type != "cuda" else torch.cuda.get_device_name(dev),
        "precision": precision,
        "threads": torch.get_num_threads(),
        "scans": num_scans,
        "batch_size": batch_size,
        "points_per_scan": int(np.median([len(s) for b in sequence for s in b])),
        "params": params,
        "macs": macs,
        "peak_memory_mb": round(peak_mb, 1),
    }
    result = {key: figures[key] for key in _RESULT_KEYS}
    if precision != "fp32":
        result.update(_versus_fp32(unfolded, sequence, preset, dev, warmup, (inf, labels)))
    return result


#: the columns of :func:`format_table`
_TABLE_HEAD = (
    "preset",
    "device",
    "prec",
    "batch",
    "params (M)",
    "MACs (G)",
    "pre-proc ms",
    "inference ms",
    "total ms",
    "memory MB",
    "classical pre ms",
    "pre speed-up",
    "scans/s",
    "matmul GF/s",
    "achieved",
    "vs fp32",
)


def _table_row(r: dict[str, Any]) -> list[str]:
    """The cells of one result in the columns of ``_TABLE_HEAD``."""

    def ms(k: str) -> str:
        return f"{r[k]['median']:.1f} / {r[k]['p90']:.1f}"

    vs = (
        f"{r['speedup_vs_fp32']:.2f}x, {100 * r['label_agreement_vs_fp32']:.2f}% agree"
        if "speedup_vs_fp32" in r
        else "-"
    )
    return [
        r["preset"],
        r["device"],
        r["precision"],
        str(r.get("batch_size", 1)),
        f"{r['params'] / 1e6:.3f}",
        f"{r['macs'] / 1e9:.1f}",
        ms("preprocess_ms"),
        ms("inference_ms"),
        ms("total_ms"),
        f"{r['peak_memory_mb']:.0f}",
        ms("classical_preprocess_ms"),
        f"{r['preprocess_speedup']:.2f}x",
        f"{r.get('scans_per_s', 0):.1f}",
        f"{r['matmul_gflops']:.0f}",
        f"{r['achieved_fraction']:.2f}",
        vs,
    ]


def format_table(results: list[dict]) -> str:
    """Results as a text table in the form of the paper's Table I."""
    head = list(_TABLE_HEAD)
    rows = [_table_row(r) for r in results]
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=False)) + " |"

    out = [line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(row) for row in rows]
    out.append(
        "times: median / p90 per call (one call = 'batch' scans); MACs per scan; 'achieved' = "
        "2*MACs*batch/inference time as a fraction of the fp32 matmul rate measured in this run"
    )
    return "\n".join(out)
