"""Small fleets for the ``harpnext fleet`` tests: logs of every container, and output checks.

Every log is written by the real writers (``tests.helpers.logs``); outputs are read back with the
``mcap`` reader and ``pyarrow``.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from tests.helpers.logs import make_cloud, read_mcap, write_ros1_bag, write_ros2_bag, write_ros2_mcap

ROOT = Path(__file__).resolve().parents[2]
POINTS = 300  # points per scan: the network's cost is per range image, so keep the scans few


def write_fleet(root: Path, scans: int = 1, copies: int = 1, seed: int = 0) -> dict[str, int]:
    """MCAP files, ROS 1 bags and ROS 2 bag folders under ``root`` (some nested); {rel: scans}."""
    logs: dict[str, int] = {}
    for c in range(copies):
        s = seed + 10 * c
        clouds = {"/points": [make_cloud("plain", POINTS, seed=s + i) for i in range(scans)]}
        (root / "day1").mkdir(parents=True, exist_ok=True)
        write_ros2_mcap(root / "day1" / f"drive{c}.mcap", clouds)
        logs[f"day1/drive{c}.mcap"] = scans
        write_ros1_bag(root / f"old{c}.bag", clouds)
        logs[f"old{c}.bag"] = scans
        write_ros2_bag(root / "day2" / f"bag{c}", clouds)
        logs[f"day2/bag{c}"] = scans
    return logs


def output_name(rel: str, fmt: str) -> str:
    stem = rel.rsplit(".", 1)[0] if rel.endswith((".mcap", ".bag")) else rel
    return f"{stem}.{fmt}"


def outputs_in(out: Path) -> list[str]:
    """Every file under OUT except the manifest folder, relative, sorted."""
    return sorted(
        p.relative_to(out).as_posix()
        for p in out.rglob("*")
        if p.is_file() and "_harpnext" not in p.relative_to(out).parts
    )


def check_output(path: Path, scans: int) -> None:
    """A complete output: readable end to end by the real reader, with one labelled scan per input scan."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        assert table.num_rows == scans
        assert all(len(lab) == POINTS for lab in table.column("label").to_pylist())
        return
    res = read_mcap(path)
    labelled = [m for m in res["messages"] if m[0].endswith("/labelled")]
    assert len(labelled) == scans
    assert json.loads(res["metadata"]["harpnext"]["topics"]) == {"/points": "/points/labelled"}


def check_fleet(out: Path, logs: dict[str, int], fmt: str = "mcap") -> None:
    """Exactly one complete output per log, nothing else, no temporary file anywhere under OUT."""
    expected = sorted(output_name(rel, fmt) for rel in logs)
    assert outputs_in(out) == expected
    for rel, scans in logs.items():
        check_output(out / output_name(rel, fmt), scans)
    temps = [p for p in out.rglob("*") if ".tmp-" in p.name]
    assert temps == []


def fleet_command(src: Path, out: Path, weights: Path, *extra: str) -> list[str]:
    """``python -m pipeline fleet`` of ``src`` into ``out`` on the CPU, one worker, quiet."""
    import sys

    cmd = [sys.executable, "-m", "pipeline", "fleet", str(src), "-o", str(out), "-w", str(weights)]
    return [*cmd, "--device", "cpu", "--workers", "1", "--cpus-per-worker", "1", "-q", *extra]


def start_fleet(cmd: list[str], **popen: object) -> subprocess.Popen[bytes]:
    """Start ``cmd`` from the repository root (stdout and stderr piped)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **popen)  # type: ignore[call-overload]


def done_records(out: Path) -> set[str]:
    """The inputs with a done status record under OUT (before compaction)."""
    records = (out / "_harpnext" / "records").glob("*.json")
    return {r["rel"] for r in (json.loads(p.read_text()) for p in records) if r["status"] == "done"}


def writing(out: Path) -> list[Path]:
    """The outputs being written now: their hidden temporary files."""
    return [p for p in out.rglob(".*.tmp-*") if "_harpnext" not in p.parts]


def wait_for(
    proc: subprocess.Popen[bytes], what: str, check: Callable[[], object], limit: float = 240.0
) -> None:
    """Poll ``check`` until it holds; fail the test when the run ends first or ``limit`` s pass."""
    import pytest

    t_end = time.monotonic() + limit
    while time.monotonic() < t_end:
        if check():
            return
        if proc.poll() is not None:
            assert proc.stderr is not None
            pytest.fail(f"the run ended (rc {proc.returncode}) before {what}: {proc.stderr.read().decode()}")
        time.sleep(0.01)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")
