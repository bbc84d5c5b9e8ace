"""``harpnext train``: train HARP-NeXt on a converted dataset into a run folder.

Several processes (GPUs, nodes) with the same command line under ``torchrun``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from harpnext.errors import InputError, RunExistsError
from pipeline.commands.option_group import shared_fields, takes_options
from pipeline.commands.train_display import TrainDisplay

if TYPE_CHECKING:
    from harpnext.train.loop import TrainConfig, TrainResult

DatasetArg = Annotated[
    Path,
    typer.Argument(
        help="Dataset folder (manifest.json + Parquet scans, from `harpnext convert` or "
        "`harpnext synth --dataset`), or one scan-schema .parquet (e.g. `harpnext label -o x.parquet`).",
    ),
]
RunOpt = Annotated[
    Path, typer.Option("-o", "--output", help="Run folder (checkpoint, metrics.jsonl, best.safetensors).")
]


@dataclass(frozen=True)
class TrainFlags:
    """``train``'s options; where a name is also a ``TrainConfig`` field it means the same."""

    preset: Annotated[str, typer.Option(help="nuscenes or semantickitti.")] = "nuscenes"
    epochs: Annotated[int, typer.Option(help="Epochs (the paper: 80).")] = 80
    batch_size: Annotated[
        int,
        typer.Option(
            "--batch-size", help="Scans per batch and process (the paper: 4 nuScenes, 2 SemanticKITTI)."
        ),
    ] = 4
    workers: Annotated[int, typer.Option(help="DataLoader worker processes.")] = 2
    lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW).")] = 1e-3
    min_lr: Annotated[
        float, typer.Option("--min-lr", help="Learning rate at the last iteration (cosine).")
    ] = 1e-5
    weight_decay: Annotated[float, typer.Option("--weight-decay", help="AdamW weight decay.")] = 0.003
    warmup_epochs: Annotated[
        float, typer.Option("--warmup-epochs", help="Linear warm-up, in epochs (per iteration).")
    ] = 4.0
    accum: Annotated[int, typer.Option(help="Gradient accumulation: batches per optimiser step.")] = 1
    device: Annotated[
        str, typer.Option(help="auto, cpu, cuda or cuda:N (torchrun sets one GPU per process).")
    ] = "auto"
    precision: Annotated[
        str, typer.Option(help="auto (fp16 autocast on CUDA, fp32 on CPU), fp32, fp16 or bf16.")
    ] = "auto"
    seed: Annotated[
        int, typer.Option(help="Seed of every random draw (order, augmentation, initialisation).")
    ] = 0
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the run in OUTPUT from its last checkpoint.")
    ] = False
    max_scans: Annotated[
        int | None, typer.Option("--max-scans", help="Train on a seeded random subset of this many scans.")
    ] = None
    scans_per_epoch: Annotated[
        int | None,
        typer.Option(
            "--scans-per-epoch",
            help="An epoch is this many scans, a new seeded draw from the split each epoch "
            "(shorter epochs on big datasets).",
        ),
    ] = None
    max_val_scans: Annotated[
        int | None, typer.Option("--max-val-scans", help="Validate on a subset of this many scans.")
    ] = None
    max_points: Annotated[
        int | None, typer.Option("--max-points", help="Random subset of points per training scan.")
    ] = None
    train_split: Annotated[str, typer.Option("--train-split", help="Split to train on.")] = "train"
    val_split: Annotated[
        str,
        typer.Option("--val-split", help="Split for validation and best-weights selection ('' for none)."),
    ] = "val"
    no_augment: Annotated[bool, typer.Option("--no-augment", help="Train without augmentation.")] = False
    augment: Annotated[
        list[str],
        typer.Option(
            "--augment",
            help="Override an augmentation setting, KEY=VALUE (e.g. frustum_mix=0.3). Repeatable.",
        ),
    ] = field(default_factory=list)
    init: Annotated[
        Path | None,
        typer.Option("--init", help="Start from these weights (fine-tuning) instead of a fresh network."),
    ] = None
    finetune: Annotated[
        bool,
        typer.Option(
            "--finetune",
            help="Fine-tune --init WEIGHTS on a few to a few hundred scans: a short schedule, lr 3e-4, "
            "BatchNorm momentum 0.1, augmentation on, batch 2 (options not given take the recipe's "
            "values; see docs/training.md).",
        ),
    ] = False
    bn_momentum: Annotated[
        float | None,
        typer.Option(
            "--bn-momentum", help="BatchNorm momentum (network default 0.01; larger suits short runs)."
        ),
    ] = None
    bn_frozen: Annotated[
        bool,
        typer.Option(
            "--bn-frozen",
            help="BatchNorm normalises with the start weights' statistics and keeps them (--init); "
            "the scale and shift still train.",
        ),
    ] = False
    crop: Annotated[
        int | None,
        typer.Option(
            "--crop",
            help="Train on random windows of this many range-image columns (a multiple of the "
            "network's stride of 8): a step costs about that share of a whole scan's.",
        ),
    ] = None
    row_fill: Annotated[
        str,
        typer.Option(
            "--row-fill",
            help="auto, on or off: virtual points (labelled ignore) in the range-image rows a sparse "
            "sensor leaves empty, as label adds them; auto: the scans that need it.",
        ),
    ] = "auto"
    grad_clip: Annotated[float | None, typer.Option("--grad-clip", help="Clip the gradient norm.")] = None
    deterministic: Annotated[
        bool,
        typer.Option(
            "--deterministic/--fast", help="Deterministic kernels (bit-for-bit --resume) or the fastest ones."
        ),
    ] = True
    threads: Annotated[int | None, typer.Option(help="torch CPU threads.")] = None
    export: Annotated[
        Path | None, typer.Option("--export", help="Also write the best weights here when training ends.")
    ] = None
    export_fp16: Annotated[
        bool,
        typer.Option("--export-fp16", help="Write --export in fp16 (half the size; loading casts to fp32)."),
    ] = False
    log_every: Annotated[
        int,
        typer.Option(
            "--log-every",
            help="Plain log line every N iterations (default: 10 when stderr is not a terminal).",
        ),
    ] = 0
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")] = False


def _parse_overrides(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (VALUE parsed as JSON when it is JSON, else kept as a string)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--augment expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def _check_inputs(dataset: Path, flags: TrainFlags) -> None:
    from harpnext.presets import get_preset

    try:
        get_preset(flags.preset)
    except KeyError as exc:
        raise InputError(str(exc.args[0])) from None
    if not dataset.is_dir() and not (dataset.is_file() and dataset.suffix == ".parquet"):
        raise InputError(f"{dataset}: no such dataset folder or scan-schema .parquet")


def _train_config(dataset: Path, output: Path, flags: TrainFlags) -> TrainConfig:
    from harpnext.train.loop import TrainConfig

    return TrainConfig(
        **shared_fields(flags, TrainConfig)
        | {
            "dataset": str(dataset),
            "output": str(output),
            "val_split": flags.val_split or None,
            "augment": _parse_overrides(flags.augment),
            "init_weights": str(flags.init) if flags.init else None,
        }
    )


#: where an option's value came from when the user gave it (click's ParameterSource names; typer
#: ships its own copy of click, so the enum is matched by name, not by class)
GIVEN_SOURCES = frozenset({"COMMANDLINE", "ENVIRONMENT", "PROMPT"})


def given_options(ctx: typer.Context, flags: TrainFlags) -> frozenset[str]:
    """The options of ``flags`` the user gave (command line or environment), whatever their value."""
    sources = {f.name: ctx.get_parameter_source(f.name) for f in fields(flags)}
    return frozenset(n for n, src in sources.items() if getattr(src, "name", None) in GIVEN_SOURCES)


@takes_options()
def train_command(ctx: typer.Context, dataset: DatasetArg, output: RunOpt, flags: TrainFlags) -> None:
    """Train HARP-NeXt: the paper's loss, AdamW with warm-up + cosine, every augmentation with its
    probability; a checkpoint every epoch, best weights by validation mIoU as OUTPUT/best.safetensors."""
    import torch

    from harpnext.train.loop import train

    _check_inputs(dataset, flags)
    if flags.threads:
        torch.set_num_threads(flags.threads)
    config = _train_config(dataset, output, flags)
    if flags.export is not None and flags.export.exists() and flags.export.is_dir():
        raise InputError(f"--export {flags.export} is a folder; give a file name ending in .safetensors")
    run = train
    if flags.finetune:
        config, run = _finetune(config, given_options(ctx, flags), flags.quiet)
    display = TrainDisplay(flags.quiet, flags.log_every)
    try:
        result = run(config, resume=flags.resume, reporter=display)
    except RunExistsError as exc:
        exc.hint = "use --resume to continue it or choose another folder"
        raise
    finally:
        display.close()
    _finish(result, output, flags)


def _finetune(
    config: TrainConfig, given: frozenset[str], quiet: bool
) -> tuple[TrainConfig, Callable[..., TrainResult]]:
    """The config under the fine-tuning recipe, options in ``given`` kept (said in one line), and the
    recipe's runner."""
    from harpnext.train.finetune import describe, finetune, finetune_config, training_scans

    scans = training_scans(config)
    tuned = finetune_config(config, given, scans=scans)
    if not quiet:
        typer.echo(describe(tuned, config.scans_per_epoch or scans), err=True)
    return tuned, finetune


def _finish(result: TrainResult, output: Path, flags: TrainFlags) -> None:
    """Export the best weights when asked, and say where they are."""
    if flags.export is not None and result.best_weights is not None:
        from harpnext.train.loop import export_run_weights

        export_run_weights(output, flags.export, fp16=flags.export_fp16)
        if not flags.quiet:
            typer.echo(f"exported {flags.export}{' (fp16)' if flags.export_fp16 else ''}", err=True)
    if result.best_weights is not None and not flags.quiet:
        best = "-" if result.best_miou is None else f"{100 * result.best_miou:.1f}"
        typer.echo(
            f"{result.epochs_done} epochs, {result.steps} steps; best mIoU {best}; "
            f"weights: {result.best_weights}",
            err=True,
        )


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
