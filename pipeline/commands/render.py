"""``harpnext render LOG -o scan.png``: a picture of a labelled scan (BEV + range image, by class)."""

from __future__ import annotations

from pathlib import Path

import typer

from harpnext.errors import InputError


def render(
    log: Path = typer.Argument(..., help="Labelled .mcap (from `harpnext label`) or our .parquet output."),
    output: Path = typer.Option(
        ..., "--output", "-o", help="PNG to write; with --every, a folder for one PNG per scan."
    ),
    scan: int | None = typer.Option(None, "--scan", "-k", min=0, help="Render the K-th scan (0-based)."),
    at_time: float | None = typer.Option(
        None, "--time", help="Render the scan nearest this many seconds after the first labelled scan."
    ),
    every: int | None = typer.Option(None, "--every", min=1, help="Render every N-th scan into folder -o."),
    topic: str | None = typer.Option(
        None, "--topic", "-t", help="Input topic to render (default: the first labelled topic)."
    ),
    extent: float = typer.Option(50.0, "--extent", min=1.0, help="Half-width of the bird's-eye view in m."),
    size: int = typer.Option(480, "--size", min=64, max=4096, help="Side of each bird's-eye panel in px."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing PNGs."),
) -> None:
    """Render a labelled scan coloured by class, with a legend; truth | prediction | disagreement where
    the log has <topic>/ground_truth."""
    from pipeline.review.render_job import RenderRequest, run_render

    if sum(v is not None for v in (scan, at_time, every)) > 1:
        raise typer.BadParameter("give at most one of --scan, --time, --every")
    if not log.exists():
        raise InputError(f"{log}: no such file")
    written = run_render(
        RenderRequest(
            log=log,
            output=output,
            scan=scan,
            time_s=at_time,
            every=every,
            topic=topic,
            extent_m=extent,
            bev_px=size,
            overwrite=overwrite,
        )
    )
    for path in written:
        typer.echo(str(path))


def register(app: typer.Typer) -> None:
    app.command("render", no_args_is_help=True)(render)
