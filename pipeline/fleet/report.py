"""``OUT/_harpnext/report.json``: per-input status, totals, class shares, worker speeds, scans to review."""

from __future__ import annotations

import json
from typing import Any

from pipeline.fleet.layout import REPORT
from pipeline.fleet.manifest import DONE, Record
from pipeline.fleet.storage import Store

IGNORED_ID = 255  # the class id of ignored points in ``Record.class_counts``


def build_report(
    records: list[Record],
    *,
    class_names: tuple[str, ...],
    run: dict[str, Any],
    review_scans: int,
) -> dict[str, Any]:
    """The report of a fleet from its records (this run's and the done ones it skipped)."""
    done = [r for r in records if r.status == DONE]
    return {
        "run": run,
        "totals": totals(records, done),
        "class_shares": class_shares(done, class_names),
        "workers": worker_speeds(done),
        "review_first": review_first(done, review_scans),
        "inputs": [input_row(r) for r in sorted(records, key=lambda r: r.rel)],
    }


def totals(records: list[Record], done: list[Record]) -> dict[str, Any]:
    """Inputs by status, and the scans, points and labelling seconds of the done ones."""
    by_status: dict[str, int] = {}
    for r in records:
        by_status[r.status] = by_status.get(r.status, 0) + 1
    return {
        "inputs": len(records),
        **by_status,
        "scans": sum(r.scans for r in done),
        "points": sum(r.points for r in done),
        "label_seconds": sum(r.seconds for r in done),
    }


def class_shares(done: list[Record], class_names: tuple[str, ...]) -> dict[str, float]:
    """Each class's share of the done inputs' points, and the ignored points' share."""
    counts = [0] * 256
    for r in done:
        for i, c in enumerate(r.class_counts or ()):
            counts[i] += int(c)
    total_points = max(sum(counts), 1)
    shares = {name: counts[i] / total_points for i, name in enumerate(class_names)}
    shares["ignored"] = counts[IGNORED_ID] / total_points
    return shares


def worker_speeds(done: list[Record]) -> list[dict[str, Any]]:
    """Logs, scans, seconds and scans per second of each worker (on its device), by worker name."""
    speed: dict[str, dict[str, Any]] = {}
    for r in done:
        key = f"{r.worker} ({r.device})"
        s = speed.setdefault(
            key, {"worker": r.worker, "device": r.device, "logs": 0, "scans": 0, "seconds": 0.0}
        )
        s["logs"] += 1
        s["scans"] += r.scans
        s["seconds"] += r.seconds
    for s in speed.values():
        s["scans_per_s"] = s["scans"] / s["seconds"] if s["seconds"] > 0 else 0.0
    return sorted(speed.values(), key=lambda s: s["worker"])


def review_first(done: list[Record], review_scans: int) -> list[dict[str, Any]]:
    """The ``review_scans`` scans of the whole fleet with the lowest mean score, lowest first."""
    return sorted(
        (
            {"log": r.input, "topic": t, "log_time_ns": int(lt), "mean_score": float(sc)}
            for r in done
            for sc, t, lt in r.review
        ),
        key=lambda x: x["mean_score"],
    )[:review_scans]


def input_row(r: Record) -> dict[str, Any]:
    """One input's row of the report's table."""
    return {
        "input": r.input,
        "status": r.status,
        "output": r.output,
        "scans": r.scans,
        "points": r.points,
        "seconds": r.seconds,
        "worker": r.worker,
        "device": r.device,
        "node": r.node,
        "attempts": r.attempts,
        "error": r.error,
    }


def write_report(store: Store, report: dict[str, Any]) -> None:
    """Write the report to ``OUT/_harpnext/report.json`` whole."""
    store.write_text(REPORT, json.dumps(report, indent=2))
