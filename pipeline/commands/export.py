"""``harpnext export``: a command group whose first argument is a subcommand name or a labelled LOG.

``harpnext export LOG --to pcd|segments -o DIR [--review K]`` hands scans to annotators (it runs
the ``scans`` subcommand, listed in ``export --help``); other exports are subcommands of the group
(``harpnext export NAME ...``), e.g. ``harpnext export onnx WEIGHTS -o model.onnx``. A first
argument that is not a subcommand name is taken as a LOG. A new export is one more
``@export_app.command("NAME")`` (here or in a module that imports ``export_app``).
"""

from __future__ import annotations

from pathlib import Path

import typer
from typer.core import TyperGroup

from pipeline.output_guard import check_overwrite

SCANS = "scans"


class ExportGroup(TyperGroup):
    """A group that falls back to the ``scans`` subcommand when its first argument is a LOG."""

    # typer.Context: what typer passes; the base class names typer's private vendored click Context
    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:  # type: ignore[override]
        first = next((a for a in args if not a.startswith("-")), None)
        if (
            first is not None
            and first not in self.commands
            and not any(a in ("-h", "--help") for a in args[:1])
        ):
            args = [SCANS, *args]
        return super().parse_args(ctx, args)


export_app = typer.Typer(
    name="export",
    cls=ExportGroup,
    no_args_is_help=True,
    help="Export labelled scans for annotators (export scans LOG --to pcd|segments -o DIR; "
    "`export LOG ...` is short for it), or the network (export onnx WEIGHTS -o FILE).",
)


@export_app.command(SCANS, no_args_is_help=True)
def scans(
    log: Path = typer.Argument(..., help="Labelled .mcap (from `harpnext label`) or our .parquet output."),
    to: str = typer.Option(
        "pcd", "--to", help="pcd (PCD v0.7 binary) or segments (PCD + Segments.ai labels)."
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Folder to write the files into."),
    review: int | None = typer.Option(
        None, "--review", min=1, help="Export only the K scans to review first (see --rank)."
    ),
    rank: str = typer.Option(
        "score",
        "--rank",
        help="How --review picks scans: score (lowest mean score), entropy (highest mean entropy; "
        "needs a log labelled with --uncertainty) or balanced (uncertain points of every predicted "
        "class covered, rare ones too). See docs/review.md.",
    ),
    spread: bool = typer.Option(
        True,
        "--spread/--no-spread",
        help="With --review K: at most one scan from each of K stretches of the log, the ranking's "
        "first there (neighbouring scans are near copies; the most uncertain come in runs). "
        "--no-spread: the ranking's first K wherever they are.",
    ),
    topic: str | None = typer.Option(None, "--topic", "-t", help="Only scans of this input topic."),
    low_score: float = typer.Option(0.5, "--low-score", min=0.0, max=1.0, help="Low-score threshold."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files."),
) -> None:
    """Write PCD files (x y z intensity label rgb score) or Segments.ai segmentation labels per scan
    (``export LOG ...`` without the word ``scans`` does the same)."""
    from pipeline.review.annotator_export import FORMATS, export_scans
    from pipeline.review.ranking import RANKINGS

    if to not in FORMATS:
        raise typer.BadParameter(f"{to!r} is not one of {', '.join(FORMATS)}", param_hint="--to")
    if rank not in RANKINGS:
        raise typer.BadParameter(f"{rank!r} is not one of {', '.join(RANKINGS)}", param_hint="--rank")
    done = export_scans(
        log,
        output,
        fmt=to,
        review=review,
        topic=topic,
        overwrite=overwrite,
        threshold=low_score,
        ranking=rank,
        spread=spread,
    )
    for s in done:
        typer.echo(f"{s.name}  mean score {s.mean_score:.3f}  low {s.low_score_share:.1%}")
    typer.echo(f"{len(done)} scan(s) -> {output}")


@export_app.command("onnx", no_args_is_help=True)
def export_onnx_cmd(
    weights: Path = typer.Argument(..., help="Our safetensors weights file."),
    output: Path = typer.Option(..., "-o", "--output", help="ONNX file to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output file."),
) -> None:
    """Write the BN-folded network as ONNX (opset 18): input ``points`` (N, 4) float32 x, y, z,
    intensity of one scan, N dynamic; output ``logits`` (N, classes). Pre-processing (projection,
    pixel means, features) is inside the graph; drop non-finite and all-zero points beforehand."""
    from harpnext.inference.onnx_export import export_onnx
    from harpnext.inference.weights_file import network_from_weights

    check_overwrite(output, overwrite)
    model, meta = network_from_weights(weights)
    export_onnx(model, output)
    typer.echo(f"wrote {output} (preset {meta['preset']}, input points (N, 4), output logits (N, classes))")


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
