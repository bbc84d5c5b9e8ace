"""This run's account of every input: each one that ends is written to the manifest at once and counted.

Writing the record as soon as its input ends is what makes a fleet resumable: a run killed at any
moment loses only the logs in flight, which the next run labels again. The record is not kept
here: the counts are, and the report reads the records back from the manifest, one at a time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pipeline.fleet.job import Outcome, Task
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.manifest import DONE, Manifest, Record
from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.resume import ResumeKey


def record_of(task: Task, out: Outcome, status: str, key: ResumeKey) -> Record:
    """The manifest record of ``task``'s input ending with ``status`` after ``out``, finished now."""
    log = task.log
    return Record(
        input=log.uri,
        rel=log.rel,
        size=log.size,
        identity=log.identity,
        weights_sha256=key.weights_sha256,
        settings_hash=key.settings_hash,
        status=status,
        attempts=task.attempt,
        finished_at=time.time(),
        **out.result_fields(),
    )


class Ledger:
    """Where this run's inputs end (the manifest) and the progress they make (counts, not records)."""

    def __init__(
        self,
        manifest: Manifest,
        key: ResumeKey,
        progress: FleetProgress,
        on_progress: Callable[[FleetProgress], None] | None = None,
    ) -> None:
        self.manifest, self.key, self.progress, self.on_progress = manifest, key, progress, on_progress

    def tell(self, text: str = "") -> None:
        """Show the progress, with ``text`` as its latest event."""
        self.progress.last = text
        if self.on_progress is not None:
            self.on_progress(self.progress)

    def end(self, task: Task, out: Outcome, status: str) -> None:
        """``task``'s input ended with ``status``: record it in the manifest now, count it, tell."""
        rec = record_of(task, out, status, self.key)
        self.manifest.write(rec)
        self.progress.count(status, out.scans, out.seconds)
        rel = task.log.rel
        self.tell(f"done {rel}" if status == DONE else f"{status} {rel}: {out.error}")

    def retrying(self, log: LogInput, delay_s: float, error: str) -> None:
        """``log`` goes back in the queue for another try in ``delay_s`` seconds: count it, tell."""
        self.progress.retried += 1
        self.tell(f"retrying {log.rel} in {delay_s:.1f} s: {error}")
