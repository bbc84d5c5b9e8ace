"""``harpnext info LOG``: container, profile, duration, topics, and LiDAR cloud details."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from pipeline.commands.options import CalibrationOpt, SensorModelOpt, VelodyneTimingOpt


def info(
    log: Path = typer.Argument(
        ...,
        help="MCAP file, ROS 1 .bag file, ROS 2 bag folder, LiDAR pcap, or scan file(s) "
        "(.bin, .pcd, .ply, .las/.laz, .npy/.npz; a file or a folder of them).",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the same as JSON."),
    salvage: bool = typer.Option(
        False, "--salvage", help="Describe a truncated/corrupt log up to the damage."
    ),
    sensor_metadata: Path | None = typer.Option(
        None,
        "--sensor-metadata",
        help="Ouster sensor metadata JSON for packet logs without a metadata topic, and for pcaps.",
    ),
    calibration: CalibrationOpt = None,
    sensor_model: SensorModelOpt = None,
    velodyne_timing: VelodyneTimingOpt = "firing",
) -> None:
    """Show what LOG holds: topics with type, encoding and count; LiDAR points, fields, beams, FOV, preset."""
    from pipeline.commands.checks import choice
    from pipeline.info import format_info, inspect_log
    from pipeline.packets.velodyne_settings import TIMINGS, VelodyneSettings

    choice(velodyne_timing, TIMINGS, "--velodyne-timing")
    velodyne = VelodyneSettings(model=sensor_model, calibration=calibration, timing=velodyne_timing)
    result = inspect_log(log, salvage=salvage, sensor_metadata=sensor_metadata, velodyne=velodyne)
    typer.echo(json.dumps(result, indent=2) if as_json else format_info(result))


def register(app: typer.Typer) -> None:
    app.command("info", no_args_is_help=True)(info)
