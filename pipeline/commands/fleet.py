"""``harpnext fleet SOURCES... -o OUT``: label many logs, on this machine or a Ray cluster, resumably.

Every ``harpnext label`` job option is accepted, declared once for both commands
(:class:`pipeline.commands.options.LabelFlags`), with the same defaults.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

import typer

from pipeline.commands.checks import check_label_choices, choice
from pipeline.commands.option_group import shared_fields, takes_options
from pipeline.commands.options import LabelFlags

if TYPE_CHECKING:
    from pipeline.fleet.run import FleetProgress, FleetResult


@dataclass(frozen=True)
class FleetFlags:
    """``fleet``'s own options; the field names are ``pipeline.fleet`` ``FleetOptions``'s."""

    sources: Annotated[
        list[str],
        typer.Argument(
            help="Logs: files, folders (searched for *.mcap, *.bag and ROS 2 bag folders), globs, "
            "@list.txt (one per line) or object-store prefixes (s3://bucket/drives/).",
        ),
    ]
    output: Annotated[
        str,
        typer.Option(
            "--output", "-o", help="Output folder or object-store prefix; outputs mirror the inputs' paths."
        ),
    ]
    fmt: Annotated[str, typer.Option("--format", help="Output format: mcap or parquet.")] = "mcap"
    engine: Annotated[str, typer.Option("--engine", help="local (processes on this machine) or ray.")] = (
        "local"
    )
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            "-j",
            min=0,
            help="Workers (each loads the model once). Default: one per CUDA device, else 1.",
        ),
    ] = 0
    address: Annotated[
        str | None,
        typer.Option(
            "--address",
            help="Ray cluster: auto, HOST:6379 or ray://HOST:10001 (default: a fresh local Ray for this "
            "run, whatever cluster an earlier one left behind; an address that cannot be reached is an "
            "error within seconds).",
        ),
    ] = None
    gpus_per_worker: Annotated[
        float, typer.Option("--gpus-per-worker", min=0.0, help="Ray: GPUs per actor (fractions share a GPU).")
    ] = 0.0
    cpus_per_worker: Annotated[
        float,
        typer.Option(
            "--cpus-per-worker",
            min=0.0,
            help="CPU threads per worker (default: the CPUs divided by the workers; Ray: CPUs per actor, "
            "default the most whole CPUs a node offers each worker with all of them fitting).",
        ),
    ] = 0.0
    retries: Annotated[
        int, typer.Option("--retries", min=0, help="Retries of a transient failure (I/O, lost worker).")
    ] = 3
    retry_failed: Annotated[
        bool,
        typer.Option("--retry-failed", help="Try again the inputs that failed or were quarantined before."),
    ] = False
    force: Annotated[bool, typer.Option("--force", help="Relabel every input, done or not.")] = False
    review_scans: Annotated[
        int, typer.Option("--review", min=0, help="Scans to list in report.json to review first.")
    ] = 20


def _check_engine(run: FleetFlags) -> None:
    choice(run.fmt, ("mcap", "parquet"), "--format")
    choice(run.engine, ("local", "ray"), "--engine")
    if run.engine == "ray":
        from pipeline.fleet.ray_engine import import_ray

        import_ray()  # one line, exit 1, before anything else when Ray is missing


@takes_options()
def fleet(run: FleetFlags, job: LabelFlags) -> None:
    """Label every log of SOURCES into OUT; rerun the same command to finish an interrupted fleet."""
    from pathlib import Path

    from pipeline.fleet.run import FleetOptions, run_fleet

    check_label_choices(job)
    _check_engine(run)
    template = job.label_options(input=Path("-"), output=Path("-"), quiet=True)
    line = _ProgressLine(enabled=not job.quiet and sys.stderr.isatty())
    try:
        result = run_fleet(
            FleetOptions(**shared_fields(run, FleetOptions)), template, on_progress=line.update
        )
    finally:
        line.close()
    _report(result, job.quiet)
    if result.not_done:
        raise typer.Exit(1)


def _report(result: FleetResult, quiet: bool) -> None:
    """The summary on stderr; with ``quiet`` only the inputs not done (why the exit status is 1)."""
    bad = result.not_done
    if not quiet:
        labelled = result.total - result.skipped - len(bad)
        typer.echo(
            f"fleet: {result.total} logs, {labelled} labelled, {result.skipped} already done, "
            f"{len(bad)} not done; {result.scans} scans in total; {result.wall_s:.1f} s on "
            f"{result.workers} {result.engine} worker(s)",
            err=True,
        )
        if result.not_logs is not None and result.not_logs.skipped_count:
            typer.echo(
                f"  {result.not_logs.skipped_count} file(s) found are not logs and were skipped "
                f"(reasons in {result.report}, run.not_logs)",
                err=True,
            )
    elif bad:
        typer.echo(f"error: {len(bad)} of {result.total} logs not done; see {result.report}", err=True)
    for r in bad:  # the reason names the log too ("PATH: truncated ..."): said once
        typer.echo(f"  {r.status}: {r.input}: {r.error.removeprefix(f'{r.input}: ')}", err=True)
    if not quiet:
        typer.echo(f"  manifest: {result.manifest}\n  report: {result.report}", err=True)


class _ProgressLine:
    """One fleet-level line on a terminal: logs done / total, scans/s, ETA, failures."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.shown = False

    def update(self, p: FleetProgress) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - p.started
        labelled = p.done + p.failed + p.quarantined
        left = p.total - p.finished
        eta = elapsed / labelled * left if labelled and left else 0.0
        text = (
            f"fleet: {p.finished}/{p.total} logs, {p.scans_per_s:.1f} scans/s, ETA {eta:.0f} s, "
            f"{p.failed} failed, {p.quarantined} quarantined"
        )
        sys.stderr.write("\r\033[K" + text)
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


def register(app: typer.Typer) -> None:
    app.command("fleet", no_args_is_help=True)(fleet)
