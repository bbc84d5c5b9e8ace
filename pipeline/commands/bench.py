"""``harpnext bench``: pre-processing and inference timings in the paper's Table I form."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from harpnext.errors import InputError
from harpnext.presets import get_preset


def bench(
    preset: list[str] = typer.Option(["nuscenes", "semantickitti"], "--preset", help="Preset(s) to time."),
    device: str = typer.Option("auto", help="auto, cpu or cuda."),
    precision: str = typer.Option("fp32", help="fp32, bf16 or fp16 (projection and indices stay fp32/int)."),
    scans: int = typer.Option(20, help="Timed scans per preset (after warm-up)."),
    warmup: int = typer.Option(3, help="Untimed warm-up scans."),
    input_file: Path | None = typer.Option(
        None,
        "--input",
        help="Scan file (.bin, .npy, .npz with 'points') instead of generated scans.",
    ),
    weights: Path | None = typer.Option(
        None, help="Weights file (default: a fresh network; timing does not depend on weights)."
    ),
    batch_size: int = typer.Option(1, "--batch-size", "-b", min=1, help="Scans per timed call."),
    threads: int | None = typer.Option(None, help="torch CPU threads (default: torch's choice)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON (a list, one object per preset)."),
) -> None:
    """Time HARP-NeXt per scan: device pre-processing, inference, total (median and p90), with params,
    MACs (counted over a real forward pass), peak memory, the classical CPU pre-processing for the same
    scans and the network's achieved rate as a fraction of this machine's fp32 matmul rate."""
    import torch

    from harpnext.bench.timing import format_table, load_scans, run_benchmark
    from harpnext.inference.weights_file import load_into
    from harpnext.model.network import HARPNeXt

    if scans < 1 or warmup < 0:
        raise InputError("--scans must be >= 1 and --warmup >= 0")
    if threads:
        torch.set_num_threads(threads)
    results = []
    for name in preset:
        p = get_preset(name)
        model = HARPNeXt(p)
        if weights is not None:
            load_into(model, weights)
        data = None
        if input_file is not None:
            if not input_file.is_file():
                raise InputError(f"{input_file}: no such file")
            data = load_scans(input_file, p)
        results.append(
            run_benchmark(p, device, precision, scans, warmup, scans=data, model=model, batch_size=batch_size)
        )
        if not as_json:
            typer.echo(f"{name}: done", err=True)
    typer.echo(json.dumps(results, indent=2) if as_json else format_table(results))


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
