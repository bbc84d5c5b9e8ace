"""``harpnext convert nuscenes|semantickitti ROOT -o OUT``: public datasets -> the harpnext dataset format;
``harpnext convert annotations DIR -o OUT``: annotated exports back into one."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError

if TYPE_CHECKING:
    from pipeline.convert.common import Frame, LoadedScan, SequenceJob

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


@dataclass(frozen=True)
class _Conversion:
    """One converter's plan, in the terms the steps every conversion shares take it."""

    dataset: str  # the converter's name, also the dataset's
    labelset: str
    frame_id: str
    jobs: list[SequenceJob]
    load: Callable[[Frame], LoadedScan]
    facts: dict[str, object]  # the manifest's "source" entry beyond the converter and the root
    title: str  # the summary's first words


def _check_out(root: Path, out: Path) -> None:
    root_r, out_r = root.resolve(), out.resolve()
    if out_r == root_r or root_r in out_r.parents:
        raise InputError(f"output {out} is inside the input root {root}; the input is never modified")


def _convert(job: _Conversion, root: Path, out: Path, workers: int, quiet: bool, started: float) -> None:
    """Run the conversion's jobs into ``out`` (resuming), write the manifest, print the summary."""
    from harpnext.data import DatasetWriter
    from pipeline.convert.common import format_summary, run_jobs, skipped_entries

    labelset = get_labelset(job.labelset)
    results = run_jobs(
        job.jobs, out, labelset, job.dataset, job.frame_id, job.load, workers=workers, quiet=quiet
    )
    if not results:
        raise InputError("nothing to convert: no scans found")
    source = {"converter": job.dataset, "root": str(root.resolve()), **job.facts}
    writer = DatasetWriter(out, labelset=labelset.name, dataset=job.dataset)
    manifest = writer.finish(extra={"source": source, "skipped": skipped_entries(results)})
    title = f"{job.title} -> {out} in {time.monotonic() - started:.1f} s"
    typer.echo(format_summary(title, results, manifest))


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
    from pipeline.convert.common import parse_names

    started = time.monotonic()
    _check_out(root, output)
    plan = nuscenes.plan(root, version=version, scenes=parse_names(scenes))
    facts = {"version": plan.version, "splits_from": plan.split_source, "labels": plan.has_labels}
    loader = nuscenes.loader(plan.label_table)
    title = f"nuScenes {plan.version}"
    job = _Conversion("nuscenes", nuscenes.LABELSET, nuscenes.FRAME_ID, plan.jobs, loader, facts, title)
    _convert(job, root, output, workers, quiet, started)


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
    from pipeline.convert import semantickitti as kitti
    from pipeline.convert.common import parse_names

    started = time.monotonic()
    _check_out(root, output)
    plan = kitti.plan(root, sequences=parse_names(sequences))
    facts: dict[str, object] = {"labelled_sequences": plan.labelled_sequences}
    loader = kitti.loader()
    job = _Conversion(
        "semantickitti", kitti.LABELSET, kitti.FRAME_ID, plan.jobs, loader, facts, "SemanticKITTI"
    )
    _convert(job, root, output, workers, quiet, started)


def convert_annotations(
    folder: Annotated[
        Path,
        typer.Argument(
            help="folder of annotated exports, searched recursively: each drop's review.json (from "
            "`harpnext export scans`), its PCD files with the label field edited, Segments.ai label or "
            "release files",
            show_default=False,
        ),
    ],
    output: Annotated[
        Path,
        typer.Option(
            "-o", "--output", help="dataset folder (created; converting again adds to it)", show_default=False
        ),
    ],
    labelset: Annotated[
        str | None, typer.Option("--labelset", help="label set of the labels (default: review.json's)")
    ] = None,
    split: Annotated[
        str, typer.Option("--split", help="split the scans go to (val: a held-out drop)")
    ] = "train",
    skip_bad: Annotated[
        bool, typer.Option("--skip-bad", help="leave out the files that fail a check, convert the rest")
    ] = False,
    quiet: Quiet = False,
) -> None:
    """Convert annotated scans (PCD with an edited label field, Segments.ai labels) back into a
    dataset: one row per scan, every point in its exported order, the scan's log identity kept."""
    from pipeline.convert.annotations import convert_annotations as run
    from pipeline.convert.common import warn

    _check_out(folder, output)
    summary = run(folder, output, labelset=labelset, split=split, skip_bad=skip_bad)
    for line in summary.skipped:
        warn(f"left out: {line}")
    if not quiet:
        for note in summary.notes:
            typer.echo(note, err=True)
    typer.echo(summary.text())


def register(app: typer.Typer) -> None:
    convert = typer.Typer(
        help="Convert public LiDAR datasets into the harpnext dataset format (Parquet + manifest).",
        no_args_is_help=True,
    )
    convert.command("nuscenes")(convert_nuscenes)
    convert.command("semantickitti")(convert_semantickitti)
    convert.command("annotations")(convert_annotations)
    app.add_typer(convert, name="convert")
