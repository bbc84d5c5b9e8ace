"""``harpnext export onnx``: the network as an ONNX graph (the ``export`` group holds other targets too)."""

from __future__ import annotations

from pathlib import Path

import typer

from harpnext.errors import InputError

export_app = typer.Typer(help="Export the network or a labelled log to other formats.", no_args_is_help=True)


@export_app.command("onnx")
def export_onnx_cmd(
    weights: Path = typer.Argument(..., help="Our safetensors weights file."),
    output: Path = typer.Option(..., "-o", "--output", help="ONNX file to write."),
    overwrite: bool = typer.Option(False, help="Replace an existing output file."),
) -> None:
    """Write the BN-folded network as ONNX (opset 18): input ``points`` (N, 4) float32 x, y, z,
    intensity of one scan, N dynamic; output ``logits`` (N, classes). Pre-processing (projection,
    pixel means, features) is inside the graph; drop non-finite and all-zero points beforehand."""
    from harpnext.inference.onnx_export import export_onnx
    from harpnext.inference.weights_file import check_state_fits, load_weights
    from harpnext.model.network import HARPNeXt

    if output.exists() and not overwrite:
        raise InputError(f"{output} exists; pass --overwrite to replace it")
    state, meta = load_weights(weights)
    model = HARPNeXt(meta["preset"])
    check_state_fits(state, model, str(weights))
    model.load_state_dict(state)
    export_onnx(model, output)
    typer.echo(f"wrote {output} (preset {meta['preset']}, input points (N, 4), output logits (N, classes))")


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
