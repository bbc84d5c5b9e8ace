"""The fleet's queue: logs go out largest first; retries wait out their backoff before rejoining it."""

from __future__ import annotations

import heapq
import time

from pipeline.fleet.job import Task
from pipeline.fleet.log_input import LogInput

POLL_S = 0.5  # the longest the driver waits for an outcome before looking at the retries again
MIN_WAIT_S = 0.01


class TaskQueue:
    """Tasks ready to go (largest log first, then in the order queued) and retries not yet due."""

    def __init__(self, logs: list[LogInput]) -> None:
        self.ready: list[tuple[int, int, Task]] = [(-log.size, i, Task(log)) for i, log in enumerate(logs)]
        heapq.heapify(self.ready)
        self.later: list[tuple[float, int, Task]] = []  # (not before, tie, task): retries in backoff
        self.tie = len(logs)

    def __bool__(self) -> bool:
        """True while any task is ready or waiting."""
        return bool(self.ready or self.later)

    def pop(self) -> Task:
        """The next task to hand out: the largest ready log."""
        return heapq.heappop(self.ready)[2]

    def retry_later(self, task: Task, not_before: float) -> None:
        """Queue ``task`` to become ready at ``not_before`` (``time.monotonic()`` seconds)."""
        heapq.heappush(self.later, (not_before, self.tie, task))
        self.tie += 1

    def release_due(self, now: float) -> None:
        """Move the retries due by ``now`` to the ready tasks."""
        while self.later and self.later[0][0] <= now:
            _, _, task = heapq.heappop(self.later)
            heapq.heappush(self.ready, (-task.log.size, self.tie, task))
            self.tie += 1

    def wait_timeout(self) -> float:
        """How long to wait for outcomes: :data:`POLL_S`, or less when a retry falls due sooner."""
        if not self.later:
            return POLL_S
        return max(min(POLL_S, self.later[0][0] - time.monotonic()), MIN_WAIT_S)
