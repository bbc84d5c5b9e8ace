"""The run loop: hand queued logs to the engine's free workers and act on each outcome as it ends."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from pipeline.fleet.engines import Engine
from pipeline.fleet.job import Outcome, Task
from pipeline.fleet.ledger import Ledger
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.options import FleetOptions
from pipeline.fleet.policy import RETRY, backoff, drop_partial_output, final_error, next_step
from pipeline.fleet.schedule import TaskQueue


def label_all(
    engine: Engine, todo: list[LogInput], ledger: Ledger, opts: FleetOptions, local_out: Path | None
) -> None:
    """Label every log of ``todo`` on ``engine``, retrying as the policy says; closes the engine."""
    queue = TaskQueue(todo)

    def on_outcome(task: Task, out: Outcome) -> None:
        step = next_step(out, task.attempt, opts.retries)
        if step != RETRY:
            out.error = final_error(out, task.attempt)
            ledger.end(task, out, step)
            return
        drop_partial_output(local_out, task.log.rel, opts.fmt)
        delay = backoff(opts.backoff_s, task.attempt)
        queue.retry_later(Task(task.log, task.attempt + 1), time.monotonic() + delay)
        ledger.retrying(task.log, delay, out.error)

    drain(engine, queue, on_outcome)


def drain(engine: Engine, queue: TaskQueue, on_outcome: Callable[[Task, Outcome], None]) -> None:
    """Until no task is queued, waiting or running: fill the free slots, pass each outcome on."""
    busy = 0
    try:
        while queue or busy:
            queue.release_due(time.monotonic())
            while queue.ready and busy < engine.capacity():
                engine.submit(queue.pop())
                busy += 1
            for task, out in engine.wait(queue.wait_timeout()):
                busy -= 1
                on_outcome(task, out)
    except BaseException:
        engine.abort()  # interrupted or failed: no worker goes on writing into OUT
        raise
    engine.close()
