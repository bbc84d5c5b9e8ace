"""``harpnext label LOG -o OUT``: label every LiDAR scan of a log, write MCAP or Parquet."""

from __future__ import annotations

from pathlib import Path

import typer

from harpnext.errors import InputError
from harpnext.presets import PRESETS

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def _choice(value: str | None, choices, name: str) -> str | None:
    if value is not None and value not in choices:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(choices)}", param_hint=name)
    return value


def check_label_choices(
    *,
    device: str,
    precision: str,
    compression: str,
    compression_level: int | None = None,
    bad_messages: str,
    preset: str | None,
    labelled_suffix: str,
) -> None:
    """The usage checks of the options ``label`` and ``fleet`` share (exit 2 on a bad value)."""
    _choice(device if not device.startswith("cuda:") else "cuda", DEVICES, "--device")
    _choice(precision, PRECISIONS, "--precision")
    from pipeline.sinks.mcap_writer import LEVELS, check_compression

    _choice(compression, tuple(LEVELS), "--compression")
    try:
        check_compression(compression, compression_level)
    except InputError as exc:
        raise typer.BadParameter(str(exc), param_hint="--compression-level") from None
    _choice(bad_messages, ("fail", "skip"), "--bad-messages")
    _choice(preset, tuple(PRESETS), "--preset")
    if not labelled_suffix:
        raise typer.BadParameter("must not be empty", param_hint="--labelled-suffix")


def label(
    log: Path = typer.Argument(
        ...,
        help="MCAP file, ROS 1 .bag, ROS 2 bag folder, LiDAR pcap, scan file(s) (.bin, .pcd.bin, .pcd, .ply, "
        ".las/.laz, .npy/.npz: a file, folder or quoted glob), a dataset folder or a scan-schema .parquet "
        "(read-only).",
    ),
    output: Path = typer.Option(
        ...,
        "--output",
        "-o",
        help="Output .mcap (all records + labelled topics), .parquet (one row per scan, scan schema), "
        "or a folder with --format semantickitti / nuscenes-lidarseg (benchmark submission layouts).",
    ),
    output_format_name: str | None = typer.Option(
        None,
        "--format",
        help="mcap, parquet (default: by the output suffix), semantickitti "
        "(sequences/XX/predictions/NNNNNN.label) or nuscenes-lidarseg (lidarseg/<split>/<token>_lidarseg.bin "
        "+ submission.json; input: a converted nuScenes dataset).",
    ),
    fields: str | None = typer.Option(
        None,
        "--fields",
        help="Columns of headerless scan files (.bin, .npy), e.g. x,y,z,intensity,ring (_ skips one). "
        "Default: x,y,z,intensity for .bin, x,y,z,intensity,ring for nuScenes .pcd.bin.",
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
    precision: str = typer.Option(
        "auto",
        "--precision",
        help="auto (fp16 on CUDA, bf16 on CPUs with AMX/AVX-512 BF16, else fp32), fp32, bf16 or fp16.",
    ),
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
        "zstd",
        "--compression",
        help="MCAP chunk / Parquet compression: zstd, lz4 or none. The chunks of an MCAP input "
        "that are already in it are copied as they are, not compressed again.",
    ),
    compression_level: int | None = typer.Option(
        None,
        "--compression-level",
        help="zstd -7..22 (default 1, as MCAP's C++ writer; 3 compresses about 2x slower for 2-6 % "
        "fewer bytes; negative levels are faster still), lz4 0..16 (default 0), for the chunks "
        "this job compresses. Parquet: passed to pyarrow (default: its own).",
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
    bad_messages: str = typer.Option(
        "fail",
        "--bad-messages",
        help="fail: stop at an undecodable point cloud; skip: copy it through unlabelled, go on, "
        "and list it (topic, log time, reason) in the summary and the harpnext metadata.",
    ),
    sensor_metadata: Path | None = typer.Option(
        None,
        "--sensor-metadata",
        help="Ouster sensor metadata JSON, for packet logs without a metadata topic and for pcaps "
        "(default: the log's metadata topic; for a pcap, NAME.json beside it).",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar, no summary."),
    color: bool = typer.Option(
        True,
        "--color/--no-color",
        help="Labelled clouds carry each class's colour (PointCloud2: packed float32 rgb; "
        "foxglove.PointCloud: red, green, blue, alpha) so Foxglove shows the classes.",
    ),
    uncertainty: bool = typer.Option(
        False, "--uncertainty", help="Also write each point's softmax entropy (0..1) as an 'entropy' field."
    ),
    compile_network: bool = typer.Option(
        False,
        "--compile",
        help="Run the network through torch.compile: measured 1.16-1.40x faster per bf16 scan on a "
        "2-core CPU once built (fp32: within the noise), but each new point-count size compiles first "
        "(15-60 s on 2 cores); for long jobs. Needs a C++ compiler (CPU) or Triton (CUDA).",
    ),
    low_score: float = typer.Option(
        0.5,
        "--low-score",
        min=0.0,
        max=1.0,
        help="Per scan, the share of points scored below this is recorded (with the mean score).",
    ),
) -> None:
    """Label every point of the LiDAR topics of LOG with HARP-NeXt."""
    from pipeline.label import LabelOptions, run_label
    from pipeline.sinks import output_format

    check_label_choices(
        device=device,
        precision=precision,
        compression=compression,
        compression_level=compression_level,
        bad_messages=bad_messages,
        preset=preset,
        labelled_suffix=labelled_suffix,
    )
    try:
        output_format(output, output_format_name)
    except InputError as exc:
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
            compression_level=compression_level,
            intensity_scale=intensity_scale,
            salvage=salvage,
            bad_messages=bad_messages,
            sensor_metadata=sensor_metadata,
            overwrite=overwrite,
            quiet=quiet,
            color=color,
            uncertainty=uncertainty,
            low_score_threshold=low_score,
            format=output_format_name,
            fields=fields,
            compile=compile_network,
        )
    )


def register(app: typer.Typer) -> None:
    app.command("label", no_args_is_help=True)(label)
