"""``harpnext weights import|info``: bring official checkpoints into our format, inspect weights files."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from harpnext.errors import InputError, WeightsError
from harpnext.presets import get_preset
from pipeline.output_guard import check_overwrite

weights_app = typer.Typer(help="Import official checkpoints and inspect weights files.", no_args_is_help=True)


@weights_app.command("import")
def import_official(
    checkpoint: Path = typer.Argument(
        ...,
        help="Official HARP-NeXt training checkpoint (.pth), or the authors' run folder "
        "(its ckpt_best.pth, else ckpt_last.pth).",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="Our safetensors weights file to write."),
    preset: str | None = typer.Option(
        None, help="nuscenes or semantickitti (default: the one whose tensor shapes fit)."
    ),
    fp16: bool = typer.Option(False, "--fp16", help="Store tensors as float16 (half the size)."),
    overwrite: bool = typer.Option(False, help="Replace an existing output file."),
) -> None:
    """Convert an official checkpoint (loaded with weights_only=True) into our weights format.

    Reads the authors' `save_state` layout ({epoch, net, optim, scheduler, scaler, best_miou}, numpy
    scalars allowed, nothing else unpickled). A `module.` prefix (DataParallel/DDP) is stripped; every
    key must map onto our network, and the command refuses a checkpoint with missing or left-over
    keys, naming them.
    """
    import torch

    from harpnext.inference.official_import import (
        checkpoint_facts,
        convert_official_state,
        infer_preset,
        load_official_checkpoint,
        network_state,
        resolve_checkpoint_path,
    )
    from harpnext.inference.weights_file import file_sha256, save_weights
    from harpnext.model.network import HARPNeXt, count_parameters

    check_overwrite(output, overwrite)
    checkpoint = resolve_checkpoint_path(checkpoint)
    _refuse_ours(checkpoint)
    loaded = load_official_checkpoint(checkpoint)
    official = network_state(loaded, checkpoint)
    name = get_preset(preset).name if preset else infer_preset(official)
    model = HARPNeXt(name)
    model.load_state_dict(convert_official_state(official, model.state_dict()))
    facts = {
        "source": f"official checkpoint {checkpoint.name}",
        "source_sha256": file_sha256(checkpoint),
        **checkpoint_facts(loaded),
    }
    save_weights(model, output, name, facts, dtype=torch.float16 if fp16 else torch.float32)
    typer.echo(f"wrote {output} (preset {name}, {count_parameters(model):,} parameters)")


def _refuse_ours(checkpoint: Path) -> None:
    """A harpnext weights file is not an official checkpoint: nothing to import."""
    from harpnext.inference.weights_file import read_metadata

    try:
        read_metadata(checkpoint)
    except WeightsError:
        return
    raise InputError(f"{checkpoint} is already a harpnext weights file; nothing to import")


@weights_app.command("info")
def info(
    path: Path = typer.Argument(..., help="Our safetensors weights file."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Print a weights file's preset, classes, format version, parameters, range image size, size and
    sha256, after checking it loads on the preset it records."""
    from harpnext.inference.weights_file import file_sha256, network_from_weights
    from harpnext.model.network import count_parameters

    model, meta = network_from_weights(path)
    summary = {
        "path": str(path),
        "preset": meta["preset"],
        "labelset": meta.get("labelset"),
        "class_names": json.loads(meta.get("class_names", "[]")),
        "format_version": int(meta["format_version"]),
        "harpnext_version": meta.get("harpnext_version"),
        "dtype": meta.get("dtype"),
        "params": count_parameters(model),
        "range_image": f"{model.preset.height} x {model.preset.width}",
        "size_bytes": path.stat().st_size,
        "sha256": file_sha256(path),
        "metadata": {k: v for k, v in meta.items() if k not in ("class_names", "preset_config")},
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    typer.echo(f"{path}")
    for key in (
        "preset",
        "labelset",
        "format_version",
        "harpnext_version",
        "dtype",
        "params",
        "range_image",
        "size_bytes",
        "sha256",
    ):
        typer.echo(f"  {key:<17} {summary[key]}")
    typer.echo(f"  {'classes':<17} {', '.join(summary['class_names'])}")
    for key, value in summary["metadata"].items():
        if key not in summary and key not in ("format",):
            typer.echo(f"  {key:<17} {value}")


def register(app: typer.Typer) -> None:
    app.add_typer(weights_app, name="weights")
