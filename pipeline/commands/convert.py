"""``harpnext convert nuscenes|semantickitti ROOT -o OUT``: public datasets -> the harpnext dataset format."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError

# The converters (and pyarrow under them) load when a convert command runs, not whenever the
# command line starts: `harpnext label` of an MCAP never needs them.

Root = Annotated[
    Path, typer.Argument(help="dataset root folder (read only, never modified)", show_default=False)
]
Out = Annotated[
    Path,
    typer.Option(
        "-o",
        "--output",
        help="output dataset folder (created; re-running resumes)",
        show_default=False,
    ),
]
Workers = Annotated[int, typer.Option("--workers", "-j", min=1, help="processes, one sequence per task")]
Quiet = Annotated[
    bool, typer.Option("--quiet", "-q", help="no progress output (warnings and summary remain)")
]


def _finish(
    out: Path, labelset: str, dataset: str, results, source: dict, started: float, title: str
) -> None:
    from harpnext.data import DatasetWriter
    from pipeline.convert.common import format_summary, skipped_entries

    if not results:
        raise InputError("nothing to convert: no scans found")
    writer = DatasetWriter(out, labelset=labelset, dataset=dataset)
    manifest = writer.finish(extra={"source": source, "skipped": skipped_entries(results)})
    typer.echo(format_summary(f"{title} -> {out} in {time.monotonic() - started:.1f} s", results, manifest))


def _check_out(root: Path, out: Path) -> None:
    root_r, out_r = root.resolve(), out.resolve()
    if out_r == root_r or root_r in out_r.parents:
        raise InputError(f"output {out} is inside the input root {root}; the input is never modified")


def convert_nuscenes(
    root: Root,
    output: Out,
    version: Annotated[
        str | None,
        typer.Option(
            "--version",
            help="table folder: v1.0-mini, v1.0-trainval, v1.0-test (default: the only v1.0-* folder)",
        ),
    ] = None,
    scenes: Annotated[
        list[str] | None,
        typer.Option("--scenes", help="convert only these scenes (names, comma-separated or repeated)"),
    ] = None,
    workers: Workers = 1,
    quiet: Quiet = False,
) -> None:
    """Convert nuScenes lidarseg keyframes (LIDAR_TOP) into 16-class labelled scans, split by the official
    lists."""
    from pipeline.convert import nuscenes
    from pipeline.convert.common import parse_names, run_jobs

    started = time.monotonic()
    _check_out(root, output)
    plan = nuscenes.plan(root, version=version, scenes=parse_names(scenes))
    labelset = get_labelset(nuscenes.LABELSET)
    results = run_jobs(
        plan.jobs,
        output,
        labelset,
        "nuscenes",
        nuscenes.FRAME_ID,
        nuscenes.loader(plan.label_table),
        workers=workers,
        quiet=quiet,
    )
    source = {
        "converter": "nuscenes",
        "root": str(root.resolve()),
        "version": plan.version,
        "splits_from": plan.split_source,
        "labels": plan.has_labels,
    }
    _finish(output, labelset.name, "nuscenes", results, source, started, f"nuScenes {plan.version}")


def convert_semantickitti(
    root: Root,
    output: Out,
    sequences: Annotated[
        list[str] | None,
        typer.Option(
            "--sequences",
            help="convert only these sequences (e.g. 00,08; comma-separated or repeated)",
        ),
    ] = None,
    workers: Workers = 1,
    quiet: Quiet = False,
) -> None:
    """Convert SemanticKITTI into 19-class labelled scans: train 00-07,09,10; val 08; test 11-21
    (unlabelled)."""
    from pipeline.convert import semantickitti
    from pipeline.convert.common import parse_names, run_jobs

    started = time.monotonic()
    _check_out(root, output)
    plan = semantickitti.plan(root, sequences=parse_names(sequences))
    labelset = get_labelset(semantickitti.LABELSET)
    results = run_jobs(
        plan.jobs,
        output,
        labelset,
        "semantickitti",
        semantickitti.FRAME_ID,
        semantickitti.loader(),
        workers=workers,
        quiet=quiet,
    )
    source = {
        "converter": "semantickitti",
        "root": str(root.resolve()),
        "labelled_sequences": plan.labelled_sequences,
    }
    _finish(output, labelset.name, "semantickitti", results, source, started, "SemanticKITTI")


def register(app: typer.Typer) -> None:
    convert = typer.Typer(
        help="Convert public LiDAR datasets into the harpnext dataset format (Parquet + manifest).",
        no_args_is_help=True,
    )
    convert.command("nuscenes")(convert_nuscenes)
    convert.command("semantickitti")(convert_semantickitti)
    app.add_typer(convert, name="convert")
