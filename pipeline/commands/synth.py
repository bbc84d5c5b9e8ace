"""``harpnext synth``: simulate a labelled LiDAR drive through a procedural street and write it as MCAP."""

from __future__ import annotations

import time
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated

import typer

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.progress import ProgressBar


def synth(
    scans: Annotated[
        int, typer.Option("--scans", "-n", help="number of revolutions (10 per second of driving)")
    ] = 50,
    output: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--output",
            help="MCAP log to write (ROS 2: PointCloud2, ground truth, /tf, IMU)",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="world and noise seed; same seed, same drive")] = 0,
    sensor: Annotated[
        str,
        typer.Option(
            "--sensor",
            help="hdl32 (32 beams, nuScenes-like), hdl64 (64 beams, SemanticKITTI-like) or vlp16 (16 beams)",
        ),
    ] = "hdl32",
    dataset: Annotated[
        Path | None,
        typer.Option(
            "--dataset",
            help="also write the scans into this harpnext dataset folder (sequence synth-<seed>)",
            show_default=False,
        ),
    ] = None,
    split: Annotated[str, typer.Option("--split", help="dataset split of the written sequence")] = "train",
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="replace an existing output log / sequence")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress or summary output")] = False,
) -> None:
    """Simulate a drive: a rotating LiDAR ray-cast against a street world, every point labelled
    (nuScenes-16)."""
    from pipeline.synth.drive import Drive
    from pipeline.synth.mcap_log import write_drive_mcap
    from pipeline.synth.sensor import SENSORS

    if scans < 1 or scans > 100_000:
        raise InputError(f"--scans must be between 1 and 100000, got {scans}")
    if seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {seed}")
    if sensor not in SENSORS:
        raise InputError(f"unknown --sensor {sensor!r}; choose one of: {', '.join(SENSORS)}")
    if output is None and dataset is None:
        raise InputError("nothing to write: give -o/--output FILE.mcap and/or --dataset DIR")
    if output is not None:
        if output.is_dir():
            raise InputError(f"output {output} is a folder; give a file name such as drive.mcap")
        if not output.parent.is_dir():
            raise InputError(f"output folder {output.parent} does not exist")
        if output.exists() and not overwrite:
            raise OutputExistsError(f"{output} exists; pass --overwrite to replace it")
    sequence = f"synth-{seed}" if sensor == "hdl32" else f"synth-{seed}-{sensor}"

    started = time.monotonic()
    drive = Drive(seed=seed, scans=scans, sensor=sensor)
    total_points = 0

    with ExitStack() as stack:
        ds_writer = seq_writer = None
        if dataset is not None:
            from harpnext.data import DatasetWriter

            ds_writer = DatasetWriter(dataset, labelset="nuscenes16", dataset="synth")
            if ds_writer.has_sequence(split, sequence) and not overwrite:
                if not quiet:
                    typer.echo(
                        f"{dataset}: {split}/{sequence} already written; skipping it "
                        "(--overwrite replaces it)",
                        err=True,
                    )
            else:  # the sequence file appears only if the whole drive was written
                seq_writer = stack.enter_context(ds_writer.sequence(split=split, sequence=sequence))
            if seq_writer is None and output is None:  # nothing left to write
                ds_writer.finish()
                return
        progress = stack.enter_context(ProgressBar("simulating", scans, quiet=quiet))

        def on_scan(scan) -> None:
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
    if ds_writer is not None:
        ds_writer.finish()
    elapsed = time.monotonic() - started
    if not quiet:
        where = " and ".join(str(p) for p in (output, dataset and f"{dataset} ({split}/{sequence})") if p)
        typer.echo(
            f"synth: {scans} scans, {total_points:,} points ({total_points / scans:,.0f}/scan, {sensor}, "
            f"seed {seed}) -> {where} in {elapsed:.1f} s ({elapsed / scans:.3f} s/scan)",
            err=True,
        )


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
