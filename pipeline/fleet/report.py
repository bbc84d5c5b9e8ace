"""``OUT/_harpnext/report.json``: per-input status, totals, class shares, worker speeds, scans to review.

The report is built from the records one at a time (:class:`ReportBuilder`, fed by the manifest's
compaction): it holds counts, the class totals, one entry per worker and the ``review_scans``
lowest-scoring scans, never a record per input. The per-input rows go to a temporary file as they
come and are streamed into ``report.json``'s ``inputs`` (sorted by input, as the manifest is).
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import tempfile
from collections.abc import Callable, Container, Iterable
from typing import IO, Any

from pipeline.fleet.layout import REPORT
from pipeline.fleet.manifest import DONE, Record
from pipeline.fleet.storage import Store
from pipeline.fleet.streamed import streamed_write

IGNORED_ID = 255  # the class id of ignored points in ``Record.class_counts``


class ReportBuilder:
    """The report's sections, from records given one by one to :meth:`add`; rows passed to ``rows``.

    ``rels`` (the inputs of this run's sources) leaves out the records of other inputs under OUT.
    The records that are not done are kept (without their results): the run names each of them.
    """

    def __init__(
        self,
        class_names: tuple[str, ...],
        review_scans: int,
        rows: Callable[[dict[str, Any]], None],
        rels: Container[str] | None = None,
    ) -> None:
        self.class_names, self.review_scans, self.rows, self.rels = class_names, review_scans, rows, rels
        self.by_status: dict[str, int] = {}
        self.inputs = self.scans = self.points = 0
        self.label_seconds = 0.0
        self.counts = [0] * 256
        self.speed: dict[str, dict[str, Any]] = {}
        self.review: list[tuple[float, int, dict[str, Any]]] = []  # (-score, -seen, entry): max-heap
        self.seen = 0
        self.not_done: list[Record] = []

    def add(self, r: Record) -> None:
        """Count ``r`` (when it is of one of ``rels``) and pass its row on."""
        if self.rels is not None and r.rel not in self.rels:
            return
        self.inputs += 1
        self.by_status[r.status] = self.by_status.get(r.status, 0) + 1
        self.rows(input_row(r))
        if r.status != DONE:
            self.not_done.append(dataclasses.replace(r, class_counts=[], review=[]))
            return
        self.scans += r.scans
        self.points += r.points
        self.label_seconds += r.seconds
        for i, c in enumerate(r.class_counts or ()):
            self.counts[i] += int(c)
        self._worker(r)
        self._review(r)

    def _worker(self, r: Record) -> None:
        key = f"{r.worker} ({r.device})"
        s = self.speed.setdefault(
            key, {"worker": r.worker, "device": r.device, "logs": 0, "scans": 0, "seconds": 0.0}
        )
        s["logs"] += 1
        s["scans"] += r.scans
        s["seconds"] += r.seconds

    def _review(self, r: Record) -> None:
        """Keep the ``review_scans`` lowest mean scores seen so far (the first seen first among equal)."""
        for sc, t, lt in r.review:
            self.seen += 1
            entry = {"log": r.input, "topic": t, "log_time_ns": int(lt), "mean_score": float(sc)}
            heapq.heappush(self.review, (-float(sc), -self.seen, entry))
            if len(self.review) > self.review_scans:
                heapq.heappop(self.review)

    def sections(self, run: dict[str, Any]) -> dict[str, Any]:
        """Every section of the report but ``inputs``."""
        total_points = max(sum(self.counts), 1)
        shares = {name: self.counts[i] / total_points for i, name in enumerate(self.class_names)}
        shares["ignored"] = self.counts[IGNORED_ID] / total_points
        workers = sorted(self.speed.values(), key=lambda s: s["worker"])
        for s in workers:
            s["scans_per_s"] = s["scans"] / s["seconds"] if s["seconds"] > 0 else 0.0
        totals = {
            "inputs": self.inputs,
            **self.by_status,
            "scans": self.scans,
            "points": self.points,
            "label_seconds": self.label_seconds,
        }
        review = [e for _, _, e in sorted(self.review, key=lambda x: (-x[0], -x[1]))]
        return {
            "run": run,
            "totals": totals,
            "class_shares": shares,
            "workers": workers,
            "review_first": review,
        }


def build_report(
    records: Iterable[Record], *, class_names: tuple[str, ...], run: dict[str, Any], review_scans: int
) -> dict[str, Any]:
    """The report of a fleet from its records (held whole: for a few; a run streams them)."""
    rows: list[dict[str, Any]] = []
    builder = ReportBuilder(class_names, review_scans, rows.append)
    for r in sorted(records, key=lambda r: r.rel):
        builder.add(r)
    return {**builder.sections(run), "inputs": rows}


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


class RowFile:
    """The report's rows as they come, one JSON line each in a temporary file (deleted when closed)."""

    def __init__(self) -> None:
        self.file: IO[str] = tempfile.TemporaryFile("w+", encoding="utf-8")  # noqa: SIM115 - close()

    def add(self, row: dict[str, Any]) -> None:
        self.file.write(json.dumps(row) + "\n")

    def rows(self) -> Iterable[dict[str, Any]]:
        self.file.seek(0)
        for line in self.file:
            yield json.loads(line)

    def close(self) -> None:
        self.file.close()


def write_report(store: Store, sections: dict[str, Any], rows: Iterable[dict[str, Any]]) -> None:
    """Write ``report.json`` whole, its ``inputs`` streamed from ``rows`` (as ``json.dumps(indent=2)``)."""
    with streamed_write(store, REPORT) as fh:
        fh.write(b"{")
        for i, (name, value) in enumerate(sections.items()):
            text = json.dumps(value, indent=2).replace("\n", "\n  ")
            fh.write(f"{',' if i else ''}\n  {json.dumps(name)}: {text}".encode())
        fh.write(f'{"," if sections else ""}\n  "inputs": ['.encode())
        n = 0
        for n, row in enumerate(rows, 1):
            text = json.dumps(row, indent=2).replace("\n", "\n    ")
            fh.write(f"{',' if n > 1 else ''}\n    {text}".encode())
        fh.write(b"\n  ]\n}" if n else b"]\n}")
