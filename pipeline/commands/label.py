"""``harpnext label LOG -o OUT``: label every LiDAR scan of a log, write MCAP or Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.commands.checks import check_label_choices, check_output_format
from pipeline.commands.option_group import takes_options
from pipeline.commands.options import LabelFlags

LogArg = Annotated[
    Path,
    typer.Argument(
        help="MCAP file, ROS 1 .bag, ROS 2 bag folder, LiDAR pcap, scan file(s) (.bin, .pcd.bin, .pcd, .ply, "
        ".las/.laz, .npy/.npz: a file, folder or quoted glob), a dataset folder or a scan-schema .parquet "
        "(read-only); an MCAP may be an s3:// URL (read in place; an s3:// --output is streamed out).",
    ),
]
OutputOpt = Annotated[
    Path,
    typer.Option(
        "--output",
        "-o",
        help="Output .mcap (all records + labelled topics), .parquet (one row per scan, scan schema), "
        "or a folder with --format semantickitti / nuscenes-lidarseg (benchmark submission layouts).",
    ),
]
FormatOpt = Annotated[
    str | None,
    typer.Option(
        "--format",
        help="mcap, parquet (default: by the output suffix), semantickitti "
        "(sequences/XX/predictions/NNNNNN.label) or nuscenes-lidarseg (lidarseg/<split>/<token>_lidarseg.bin "
        "+ submission.json; input: a converted nuScenes dataset).",
    ),
]
FieldsOpt = Annotated[
    str | None,
    typer.Option(
        "--fields",
        help="Columns of headerless scan files (.bin, .npy), e.g. x,y,z,intensity,ring (_ skips one). "
        "Default: x,y,z,intensity for .bin, x,y,z,intensity,ring for nuScenes .pcd.bin. "
        "For files with a header (PCD, PLY, LAS, structured .npy; names matched without case): "
        "NAME=FIELD renames, e.g. intensity=scalar_Intensity (LAS: intensity=user_data), "
        "or a list names the fields in order.",
    ),
]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output.")]

# --help lists label's own options around the job's (LabelFlags) in this order
ORDER = (
    *("log", "output", "output_format_name", "fields", "weights", "preset", "device", "precision"),
    *("batch_size", "topics", "labelled_suffix", "compression", "compression_level", "intensity_scale"),
    *("salvage", "bad_messages", "sensor_metadata", "calibration", "sensor_model", "velodyne_timing"),
    *("overwrite", "quiet", "storage_options"),
    *("color", "uncertainty"),
    *("compile", "low_score_threshold", "tta", "temporal", "row_fill"),
)


@takes_options(ORDER)
def label(
    log: LogArg,
    output: OutputOpt,
    job: LabelFlags,
    output_format_name: FormatOpt = None,
    fields: FieldsOpt = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Label every point of the LiDAR topics of LOG with HARP-NeXt."""
    from pipeline.label import run_label
    from pipeline.object_store import storage_options

    check_label_choices(job)
    check_output_format(output, output_format_name)
    options = job.label_options(
        input=_url(log), output=_url(output), overwrite=overwrite, format=output_format_name, fields=fields
    )
    with storage_options(options.storage_options):
        run_label(options)


def _url(path: Path) -> Path | str:
    """An object-store URL (``s3://bucket/key``, which ``Path`` folds to ``s3:/bucket/key``) as the
    URL string the job reads in place or streams out to; any other path as it is."""
    scheme, sep, rest = str(path).partition(":/")
    if sep and scheme.isalnum() and len(scheme) > 1 and scheme != "file" and not rest.startswith("/"):
        return f"{scheme}://{rest}"
    return path


def register(app: typer.Typer) -> None:
    app.command("label", no_args_is_help=True)(label)
