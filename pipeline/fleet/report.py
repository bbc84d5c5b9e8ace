"""``OUT/_harpnext/report.json``: per-input status, totals, class shares, worker speeds, scans to review."""

from __future__ import annotations

import json

from pipeline.fleet.manifest import DONE, REPORT, Record
from pipeline.fleet.storage import Store


def build_report(
    records: list[Record],
    *,
    class_names: tuple[str, ...],
    run: dict,
    review_scans: int,
) -> dict:
    """The report of a fleet from its records (this run's and the done ones it skipped)."""
    done = [r for r in records if r.status == DONE]
    counts = [0] * 256
    for r in done:
        for i, c in enumerate(r.class_counts or ()):
            counts[i] += int(c)
    total_points = max(sum(counts), 1)
    shares = {name: counts[i] / total_points for i, name in enumerate(class_names)}
    shares["ignored"] = counts[255] / total_points
    speed: dict[str, dict] = {}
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
    review = sorted(
        (
            {"log": r.input, "topic": t, "log_time_ns": int(lt), "mean_score": float(sc)}
            for r in done
            for sc, t, lt in r.review
        ),
        key=lambda x: x["mean_score"],
    )[:review_scans]
    by_status: dict[str, int] = {}
    for r in records:
        by_status[r.status] = by_status.get(r.status, 0) + 1
    return {
        "run": run,
        "totals": {
            "inputs": len(records),
            **by_status,
            "scans": sum(r.scans for r in done),
            "points": sum(r.points for r in done),
            "label_seconds": sum(r.seconds for r in done),
        },
        "class_shares": shares,
        "workers": sorted(speed.values(), key=lambda s: s["worker"]),
        "review_first": review,
        "inputs": [
            {
                "input": r.input,
                "status": r.status,
                "output": r.output,
                "scans": r.scans,
                "points": r.points,
                "seconds": r.seconds,
                "worker": r.worker,
                "device": r.device,
                "attempts": r.attempts,
                "error": r.error,
            }
            for r in sorted(records, key=lambda r: r.rel)
        ],
    }


def write_report(store: Store, report: dict) -> None:
    store.write_text(REPORT, json.dumps(report, indent=2))
