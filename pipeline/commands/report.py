"""``harpnext report LOG|FLEET_OUT -o report.html``: one self-contained HTML page to review labels."""

from __future__ import annotations

from pathlib import Path

import typer

from harpnext.errors import InputError
from pipeline.fleet.layout import REPORT
from pipeline.output_guard import check_overwrite


def report(
    path: Path = typer.Argument(
        ..., help=f"Labelled .mcap / .parquet, or a fleet output folder (with {REPORT})."
    ),
    output: Path = typer.Option(..., "--output", "-o", help="HTML file to write."),
    review: int = typer.Option(
        5, "--review", min=0, help="How many scans to show for review (lowest mean score)."
    ),
    low_score: float = typer.Option(0.5, "--low-score", min=0.0, max=1.0, help="Low-score threshold."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing report."),
) -> None:
    """Write a report: run facts, class shares, scores, scans to review, evaluation (with truth)."""
    from harpnext.atomic import write_text_atomic
    from pipeline.review.report import report_html

    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    check_overwrite(output, overwrite)
    html = report_html(path, review=review, threshold=low_score)
    write_text_atomic(output, html)
    typer.echo(f"{output} ({len(html.encode()) / 1024:.0f} KiB)")


def register(app: typer.Typer) -> None:
    app.command("report", no_args_is_help=True)(report)
