"""The fleet's running counts, as the progress callback sees them after every event."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from pipeline.fleet.manifest import DONE, FAILED, QUARANTINED


@dataclass
class FleetProgress:
    """What the progress callback sees after every event."""

    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    quarantined: int = 0
    retried: int = 0
    scans: int = 0
    label_s: float = 0.0  # the workers' seconds on the logs that ended this run (done or not)
    started: float = field(default_factory=time.perf_counter)
    last: str = ""

    @classmethod
    def after_plan(cls, total: int, kept: Mapping[str, int]) -> FleetProgress:
        """The counts before any log is labelled: the kept records (by status) count as skipped, failed
        or quarantined."""
        return cls(
            total=total,
            skipped=kept.get(DONE, 0),
            failed=kept.get(FAILED, 0),
            quarantined=kept.get(QUARANTINED, 0),
        )

    def count(self, status: str, scans: int, seconds: float = 0.0) -> None:
        """One input ended this run with ``status`` (a manifest status): ``scans`` scans in ``seconds``."""
        self.label_s += seconds
        if status == DONE:
            self.done += 1
            self.scans += scans
        elif status == QUARANTINED:
            self.quarantined += 1
        elif status == FAILED:
            self.failed += 1

    @property
    def finished(self) -> int:
        return self.skipped + self.done + self.failed + self.quarantined

    @property
    def scans_per_s(self) -> float:
        dt = time.perf_counter() - self.started
        return self.scans / dt if dt > 0 else 0.0
