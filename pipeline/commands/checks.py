"""Usage checks of option values: a bad value is a usage error (exit 2), named by its option."""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

import typer

from harpnext.errors import InputError
from harpnext.model.row_fill import ROW_FILL_MODES
from harpnext.presets import PRESETS
from pipeline.commands.options import LabelFlags
from pipeline.packets.velodyne_settings import TIMINGS

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def choice(value: str | None, choices: Collection[str], name: str) -> str | None:
    """``value`` when it is one of ``choices`` (or None); else a usage error naming option ``name``."""
    if value is not None and value not in choices:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(choices)}", param_hint=name)
    return value


def check_label_choices(flags: LabelFlags) -> None:
    """The usage checks of the options ``label`` and ``fleet`` share."""
    from pipeline.sinks.mcap_writer import LEVELS, check_compression

    choice(flags.device if not flags.device.startswith("cuda:") else "cuda", DEVICES, "--device")
    choice(flags.precision, PRECISIONS, "--precision")
    choice(flags.compression, tuple(LEVELS), "--compression")
    try:
        check_compression(flags.compression, flags.compression_level)
    except InputError as exc:
        raise typer.BadParameter(str(exc), param_hint="--compression-level") from None
    choice(flags.bad_messages, ("fail", "skip"), "--bad-messages")
    choice(flags.velodyne_timing, TIMINGS, "--velodyne-timing")
    choice(flags.preset, tuple(PRESETS), "--preset")
    choice(flags.row_fill, ROW_FILL_MODES, "--row-fill")
    if not flags.labelled_suffix:
        raise typer.BadParameter("must not be empty", param_hint="--labelled-suffix")


def check_output_format(output: Path, name: str | None) -> None:
    """The output format ``--format`` names, or ``output``'s suffix implies, exists (else exit 2)."""
    from pipeline.sinks import output_format

    try:
        output_format(output, name)
    except InputError as exc:
        raise typer.BadParameter(str(exc), param_hint="--output") from None
