"""``harpnext synth``: simulate a labelled LiDAR drive through a procedural street and write it as MCAP."""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from harpnext.errors import InputError
from pipeline.commands.option_group import takes_options
from pipeline.output_guard import check_overwrite
from pipeline.progress import ProgressBar

if TYPE_CHECKING:
    from harpnext.data.writer import DatasetWriter, SequenceWriter
    from pipeline.synth.drive import Drive, SimScan


@dataclass(frozen=True)
class SynthFlags:
    """``synth``'s options."""

    scans: Annotated[
        int, typer.Option("--scans", "-n", help="number of revolutions (10 per second of driving)")
    ] = 50
    output: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--output",
            help="MCAP log to write (ROS 2: PointCloud2, ground truth, /tf, IMU)",
            show_default=False,
        ),
    ] = None
    seed: Annotated[int, typer.Option("--seed", help="world and noise seed; same seed, same drive")] = 0
    sensor: Annotated[
        str,
        typer.Option(
            "--sensor",
            help="hdl32 (32 beams, nuScenes-like), hdl64 (64 beams, SemanticKITTI-like) or vlp16 (16 beams)",
        ),
    ] = "hdl32"
    dataset: Annotated[
        Path | None,
        typer.Option(
            "--dataset",
            help="also write the scans into this harpnext dataset folder (sequence synth-<seed>)",
            show_default=False,
        ),
    ] = None
    split: Annotated[str, typer.Option("--split", help="dataset split of the written sequence")] = "train"
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="replace an existing output log / sequence")
    ] = False
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress or summary output")] = False

    @property
    def sequence(self) -> str:
        """The dataset sequence of the drive: ``synth-<seed>``, with the sensor unless hdl32."""
        return f"synth-{self.seed}" if self.sensor == "hdl32" else f"synth-{self.seed}-{self.sensor}"


def _check(flags: SynthFlags) -> None:
    from pipeline.synth.sensor import SENSORS

    if flags.scans < 1 or flags.scans > 100_000:
        raise InputError(f"--scans must be between 1 and 100000, got {flags.scans}")
    if flags.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {flags.seed}")
    if flags.sensor not in SENSORS:
        raise InputError(f"unknown --sensor {flags.sensor!r}; choose one of: {', '.join(SENSORS)}")
    if flags.output is None and flags.dataset is None:
        raise InputError("nothing to write: give -o/--output FILE.mcap and/or --dataset DIR")
    if flags.output is not None:
        if flags.output.is_dir():
            raise InputError(f"output {flags.output} is a folder; give a file name such as drive.mcap")
        if not flags.output.parent.is_dir():
            raise InputError(f"output folder {flags.output.parent} does not exist")
        check_overwrite(flags.output, flags.overwrite)


@takes_options()
def synth(flags: SynthFlags) -> None:
    """Simulate a drive: a rotating LiDAR ray-cast against a street world, every point labelled
    (nuScenes-16)."""
    from pipeline.synth.drive import Drive

    _check(flags)
    started = time.monotonic()
    drive = Drive(seed=flags.seed, scans=flags.scans, sensor=flags.sensor)
    with ExitStack() as stack:
        ds_writer, seq_writer = _dataset_writers(flags, stack)
        if ds_writer is not None and seq_writer is None and flags.output is None:  # nothing left to write
            ds_writer.finish()
            return
        progress = stack.enter_context(ProgressBar("simulating", flags.scans, quiet=flags.quiet))
        total_points = _simulate(drive, flags.output, seq_writer, progress)
    if ds_writer is not None:
        ds_writer.finish()
    if not flags.quiet:
        _summary(flags, total_points, time.monotonic() - started)


def _dataset_writers(
    flags: SynthFlags, stack: ExitStack
) -> tuple[DatasetWriter | None, SequenceWriter | None]:
    """With ``--dataset``: its writer, and the drive's sequence writer unless the sequence is
    already written (and not ``--overwrite``); the sequence file appears only if the whole drive was."""
    if flags.dataset is None:
        return None, None
    from harpnext.data import DatasetWriter

    ds_writer = DatasetWriter(flags.dataset, labelset="nuscenes16", dataset="synth")
    if ds_writer.has_sequence(flags.split, flags.sequence) and not flags.overwrite:
        if not flags.quiet:
            typer.echo(
                f"{flags.dataset}: {flags.split}/{flags.sequence} already written; skipping it "
                "(--overwrite replaces it)",
                err=True,
            )
        return ds_writer, None
    return ds_writer, stack.enter_context(ds_writer.sequence(split=flags.split, sequence=flags.sequence))


def _simulate(
    drive: Drive, output: Path | None, seq_writer: SequenceWriter | None, progress: ProgressBar
) -> int:
    """Run the drive into the MCAP ``output`` and/or the dataset sequence; the points simulated."""
    from pipeline.synth.mcap_log import write_drive_mcap

    total_points = 0

    def on_scan(scan: SimScan) -> None:
        nonlocal total_points
        total_points += len(scan.points)
        if seq_writer is not None:
            seq_writer.add(
                frame_index=scan.index,
                timestamp_ns=scan.stamp_ns,
                frame_id="lidar",
                points=scan.points,
                labels=scan.label,
                ring=scan.ring,
                time=scan.time,
                pose=scan.sensor_pose,
            )
        progress.advance()

    if output is not None:
        write_drive_mcap(output, drive, on_scan=on_scan)
    else:
        for scan in drive.scans():
            on_scan(scan)
    return total_points


def _summary(flags: SynthFlags, total_points: int, elapsed: float) -> None:
    dataset = flags.dataset and f"{flags.dataset} ({flags.split}/{flags.sequence})"
    where = " and ".join(str(p) for p in (flags.output, dataset) if p)
    typer.echo(
        f"synth: {flags.scans} scans, {total_points:,} points ({total_points / flags.scans:,.0f}/scan, "
        f"{flags.sensor}, seed {flags.seed}) -> {where} in {elapsed:.1f} s "
        f"({elapsed / flags.scans:.3f} s/scan)",
        err=True,
    )


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
