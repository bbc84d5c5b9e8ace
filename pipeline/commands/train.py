"""``harpnext train``: train HARP-NeXt on a converted dataset into a run folder.

Several processes (GPUs, nodes) with the same command line under ``torchrun``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

from harpnext.errors import InputError, RunExistsError
from pipeline.progress import ProgressBar


class TrainDisplay:
    """What ``harpnext train`` shows of a run (a ``harpnext.train.loop.TrainReporter``): a bar per
    epoch on a terminal, else a line every ``log_every`` iterations (default 10); a line per epoch;
    notes; nothing but warnings with ``--quiet``."""

    def __init__(self, quiet: bool, log_every: int) -> None:
        self.quiet = quiet
        self.bar: ProgressBar | None = None
        self.log_every = log_every or (0 if sys.stderr.isatty() else 10)

    def _display(self, description: str, total: int) -> ProgressBar:
        if self.bar is None:
            self.bar = ProgressBar(
                description,
                total,
                quiet=self.quiet,
                extra=("{task.fields[info]}",),
                fields={"info": ""},
                transient=False,
            )
        else:
            self.bar.start(description, total)
        return self.bar

    def note(self, message: str) -> None:
        if not self.quiet:
            typer.echo(f"note: {message}", err=True)

    def epoch_started(self, epoch: int, epochs: int, batches: int) -> None:
        self._display(f"epoch {epoch}/{epochs}", batches)

    def iteration(self, epoch: int, index: int, batches: int, loss: float, lr: float) -> None:
        if self.bar is None:  # epoch_started comes first
            return
        info = f"loss {loss:.3f} lr {lr:.2e}"
        if self.bar.active:
            self.bar.advance(info=info)
        elif self.log_every and (index + 1) % self.log_every == 0:
            self.bar.print(f"epoch {epoch} iter {index + 1}/{batches} {info}")

    def epoch_finished(self, record: dict[str, Any], epochs: int) -> None:
        from harpnext.train.loop import epoch_summary

        if self.bar is not None:
            self.bar.print(epoch_summary(record, epochs))
        elif not self.quiet:
            typer.echo(epoch_summary(record, epochs), err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _parse_overrides(items: list[str]) -> dict:
    """``KEY=VALUE`` pairs (VALUE parsed as JSON when it is JSON, else kept as a string)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--augment expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def train_command(
    dataset: Path = typer.Argument(
        ...,
        help="Dataset folder (manifest.json + Parquet scans, from `harpnext convert` or "
        "`harpnext synth --dataset`), or one scan-schema .parquet (e.g. `harpnext label -o x.parquet`).",
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Run folder (checkpoint, metrics.jsonl, best.safetensors)."
    ),
    preset: str = typer.Option("nuscenes", help="nuscenes or semantickitti."),
    epochs: int = typer.Option(80, help="Epochs (the paper: 80)."),
    batch_size: int = typer.Option(
        4,
        "--batch-size",
        help="Scans per batch and process (the paper: 4 nuScenes, 2 SemanticKITTI).",
    ),
    workers: int = typer.Option(2, help="DataLoader worker processes."),
    lr: float = typer.Option(1e-3, help="Peak learning rate (AdamW)."),
    min_lr: float = typer.Option(1e-5, "--min-lr", help="Learning rate at the last iteration (cosine)."),
    weight_decay: float = typer.Option(0.003, "--weight-decay", help="AdamW weight decay."),
    warmup_epochs: float = typer.Option(
        4.0, "--warmup-epochs", help="Linear warm-up, in epochs (per iteration)."
    ),
    accum: int = typer.Option(1, help="Gradient accumulation: batches per optimiser step."),
    device: str = typer.Option("auto", help="auto, cpu, cuda or cuda:N (torchrun sets one GPU per process)."),
    precision: str = typer.Option(
        "auto", help="auto (fp16 autocast on CUDA, fp32 on CPU), fp32, fp16 or bf16."
    ),
    seed: int = typer.Option(0, help="Seed of every random draw (order, augmentation, initialisation)."),
    resume: bool = typer.Option(
        False, "--resume", help="Continue the run in OUTPUT from its last checkpoint."
    ),
    max_scans: int | None = typer.Option(
        None, "--max-scans", help="Train on a seeded random subset of this many scans."
    ),
    scans_per_epoch: int | None = typer.Option(
        None,
        "--scans-per-epoch",
        help="An epoch is this many scans, a new seeded draw from the split each epoch "
        "(shorter epochs on big datasets).",
    ),
    max_val_scans: int | None = typer.Option(
        None, "--max-val-scans", help="Validate on a subset of this many scans."
    ),
    max_points: int | None = typer.Option(
        None, "--max-points", help="Random subset of points per training scan."
    ),
    train_split: str = typer.Option("train", "--train-split", help="Split to train on."),
    val_split: str = typer.Option(
        "val", "--val-split", help="Split for validation and best-weights selection ('' for none)."
    ),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train without augmentation."),
    augment: list[str] = typer.Option(
        [],
        "--augment",
        help="Override an augmentation setting, KEY=VALUE (e.g. frustum_mix=0.3). Repeatable.",
    ),
    init: Path | None = typer.Option(
        None, "--init", help="Start from these weights (fine-tuning) instead of a fresh network."
    ),
    bn_momentum: float | None = typer.Option(
        None,
        "--bn-momentum",
        help="BatchNorm momentum (network default 0.01; larger suits short runs).",
    ),
    grad_clip: float | None = typer.Option(None, "--grad-clip", help="Clip the gradient norm."),
    deterministic: bool = typer.Option(
        True,
        "--deterministic/--fast",
        help="Deterministic kernels (bit-for-bit --resume) or the fastest ones.",
    ),
    threads: int | None = typer.Option(None, help="torch CPU threads."),
    export: Path | None = typer.Option(
        None, "--export", help="Also write the best weights here when training ends."
    ),
    export_fp16: bool = typer.Option(
        False,
        "--export-fp16",
        help="Write --export in fp16 (half the size; loading casts to fp32).",
    ),
    log_every: int = typer.Option(
        0,
        "--log-every",
        help="Plain log line every N iterations (default: 10 when stderr is not a terminal).",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
) -> None:
    """Train HARP-NeXt: the paper's loss, AdamW with warm-up + cosine, every augmentation with its
    probability; a checkpoint every epoch, best weights by validation mIoU as OUTPUT/best.safetensors."""
    import torch

    from harpnext.presets import get_preset
    from harpnext.train.loop import TrainConfig, train

    try:
        get_preset(preset)
    except KeyError as exc:
        raise InputError(str(exc.args[0])) from None
    if not dataset.is_dir() and not (dataset.is_file() and dataset.suffix == ".parquet"):
        raise InputError(f"{dataset}: no such dataset folder or scan-schema .parquet")
    if threads:
        torch.set_num_threads(threads)
    config = TrainConfig(
        dataset=str(dataset),
        output=str(output),
        preset=preset,
        epochs=epochs,
        batch_size=batch_size,
        workers=workers,
        lr=lr,
        min_lr=min_lr,
        weight_decay=weight_decay,
        warmup_epochs=warmup_epochs,
        accum=accum,
        device=device,
        precision=precision,
        seed=seed,
        train_split=train_split,
        val_split=val_split or None,
        max_scans=max_scans,
        scans_per_epoch=scans_per_epoch,
        max_val_scans=max_val_scans,
        max_points=max_points,
        augment=_parse_overrides(augment),
        no_augment=no_augment,
        bn_momentum=bn_momentum,
        init_weights=str(init) if init else None,
        grad_clip=grad_clip,
        deterministic=deterministic,
        log_every=log_every,
        quiet=quiet,
    )
    if export is not None and export.exists() and export.is_dir():
        raise InputError(f"--export {export} is a folder; give a file name ending in .safetensors")
    display = TrainDisplay(quiet, log_every)
    try:
        result = train(config, resume=resume, reporter=display)
    except RunExistsError as exc:
        exc.hint = "use --resume to continue it or choose another folder"
        raise
    finally:
        display.close()
    if export is not None and result.best_weights is not None:
        from harpnext.train.loop import export_run_weights

        export_run_weights(output, export, fp16=export_fp16)
        if not quiet:
            typer.echo(f"exported {export}{' (fp16)' if export_fp16 else ''}", err=True)
    if result.best_weights is not None and not quiet:
        best = "-" if result.best_miou is None else f"{100 * result.best_miou:.1f}"
        typer.echo(
            f"{result.epochs_done} epochs, {result.steps} steps; best mIoU {best}; "
            f"weights: {result.best_weights}",
            err=True,
        )


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
