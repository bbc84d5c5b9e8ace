"""The network a label job runs: its weights, the loaded ``Segmenter`` and the batch size it takes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from harpnext.errors import WeightsError
from pipeline.label.options import LabelOptions

if TYPE_CHECKING:
    from harpnext import Segmenter


def resolve_weights(weights: Path | None) -> tuple[Path, bool]:
    """The weights to use: ``weights``, else the bundled demo weights; (path, is_demo)."""
    if weights is not None:
        return Path(weights), False
    from harpnext.inference.weights_file import DEMO_WEIGHTS

    if Path(DEMO_WEIGHTS).is_file():
        return Path(DEMO_WEIGHTS), True
    raise WeightsError("no weights given and no bundled demo weights in this install; pass --weights PATH")


def load_network(
    opts: LabelOptions, segmenter: Segmenter | None, say: Callable[[str], None]
) -> tuple[Segmenter, Path]:
    """The network and the path its weights are recorded under.

    ``segmenter``, when given, is used as it is (``opts.weights`` is then only recorded, "in-memory"
    if None); otherwise the weights (or the bundled demo) are loaded and described in one line.
    """
    if segmenter is not None:
        return segmenter, Path(opts.weights or "in-memory")
    weights, demo = resolve_weights(opts.weights)
    seg = segmenter_for(opts, weights)
    say(
        f"weights: {weights}{' (bundled demo)' if demo else ''}, preset {seg.preset.name}, "
        f"sha256 {(seg.weights_sha256 or '')[:12]}, device {seg.device}, "
        f"precision {seg.precision}"
        + (", compiled (each new scan size builds first: up to a minute)" if opts.compile else "")
    )
    return seg, weights


def segmenter_for(opts: LabelOptions, weights: Path) -> Segmenter:
    """The ``Segmenter`` of ``weights`` on the device, precision, preset and row fill ``opts`` name."""
    from harpnext import Segmenter

    return Segmenter.from_weights(
        weights,
        device=opts.device,
        precision=opts.precision,
        preset=opts.preset,
        compile_network=opts.compile,
        row_fill=opts.row_fill,
    )


def with_batch_size(opts: LabelOptions, seg: Segmenter) -> LabelOptions:
    """``opts`` with a batch size: its own, else what the device holds (``auto_batch_size``)."""
    if opts.batch_size is not None:
        return opts
    from harpnext.inference.batch_size import auto_batch_size

    return replace(opts, batch_size=auto_batch_size(seg.device, seg.preset, seg.precision))
