"""``harpnext label LOG -o OUT``: label every LiDAR scan of a log, write MCAP or Parquet."""

from __future__ import annotations

from pathlib import Path

import typer

from harpnext.presets import PRESETS

COMPRESSIONS = ("zstd", "lz4", "none")
DEVICES = ("auto", "cpu", "cuda")


def _choice(value: str | None, choices, name: str) -> str | None:
    if value is not None and value not in choices:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(choices)}", param_hint=name)
    return value


def label(
    log: Path = typer.Argument(
        ..., help="MCAP file, ROS 1 .bag file or ROS 2 bag folder (opened read-only)."
    ),
    output: Path = typer.Option(
        ...,
        "--output",
        "-o",
        help="Output .mcap (all records + labelled topics) or .parquet (one row per scan, scan schema).",
    ),
    weights: Path | None = typer.Option(
        None,
        "--weights",
        "-w",
        help="harpnext safetensors weights (default: the bundled demo weights, if installed).",
    ),
    preset: str | None = typer.Option(
        None, "--preset", help="Require weights of this preset: " + ", ".join(PRESETS) + "."
    ),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda."),
    precision: str = typer.Option("fp32", "--precision", help="fp32, bf16 or fp16 inference."),
    batch_size: int | None = typer.Option(
        None,
        "--batch-size",
        "-b",
        min=1,
        help="Scans per network call (default: 1 on a CPU; on CUDA what the free memory holds, <= 16).",
    ),
    topic: list[str] | None = typer.Option(
        None,
        "--topic",
        "-t",
        help="Label only this topic (repeatable). "
        "Default: every PointCloud2 / foxglove.PointCloud topic "
        "whose clouds carry no label field.",
    ),
    labelled_suffix: str = typer.Option(
        "/labelled", "--labelled-suffix", help="Suffix of the labelled output topics."
    ),
    compression: str = typer.Option(
        "zstd", "--compression", help="MCAP chunk / Parquet compression: zstd, lz4 or none."
    ),
    intensity_scale: float | None = typer.Option(
        None,
        "--intensity-scale",
        help="Multiply raw intensity "
        "by this instead of the automatic rule (0..1 or 0..255 "
        "scaled to the preset's range).",
    ),
    salvage: bool = typer.Option(
        False,
        "--salvage",
        help="On a truncated/corrupt log, label every complete "
        "message before the damage and write a valid output.",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar, no summary."),
) -> None:
    """Label every point of the LiDAR topics of LOG with HARP-NeXt."""
    from pipeline.label import LabelOptions, run_label
    from pipeline.sinks import output_format

    _choice(device if not device.startswith("cuda:") else "cuda", DEVICES, "--device")
    _choice(precision, ("fp32", "bf16", "fp16"), "--precision")
    _choice(compression, COMPRESSIONS, "--compression")
    _choice(preset, tuple(PRESETS), "--preset")
    if not labelled_suffix:
        raise typer.BadParameter("must not be empty", param_hint="--labelled-suffix")
    try:
        output_format(output)
    except Exception as exc:
        raise typer.BadParameter(str(exc), param_hint="--output") from None
    run_label(
        LabelOptions(
            input=log,
            output=output,
            weights=weights,
            preset=preset,
            device=device,
            precision=precision,
            batch_size=batch_size,
            topics=tuple(topic or ()),
            labelled_suffix=labelled_suffix,
            compression=compression,
            intensity_scale=intensity_scale,
            salvage=salvage,
            overwrite=overwrite,
            quiet=quiet,
        )
    )


def register(app: typer.Typer) -> None:
    app.command("label", no_args_is_help=True)(label)
