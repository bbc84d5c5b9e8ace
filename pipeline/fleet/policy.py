"""What a worker's outcome does to its input: end it (done, quarantined, failed) or retry it later.

Bad input is quarantined after one try (labelling it again gives the same error). A transient
failure (I/O, object-store errors, a lost worker) goes back in the queue after a backoff of
``backoff_s * 2**(attempt-1)``, at most :data:`MAX_BACKOFF_S`, until ``retries`` more tries are
spent; then, like an internal error, it fails the input. A lost worker (killed, crashed, its node
gone) is retried the same way, on any live worker, but once it has happened on every try the input
is quarantined with that reason: a log that kills each worker it is given is not retried forever.
"""

from __future__ import annotations

from pathlib import Path

from harpnext.atomic import stale_temps
from pipeline.fleet.job import BAD_INPUT, DONE, TRANSIENT, WORKER_LOST, Outcome
from pipeline.fleet.kinds import output_rel
from pipeline.fleet.manifest import DONE as DONE_STATUS
from pipeline.fleet.manifest import FAILED, QUARANTINED

RETRY = "retry"
MAX_BACKOFF_S = 30.0


def next_step(out: Outcome, attempt: int, retries: int) -> str:
    """The manifest status ``out`` ends its input with, or :data:`RETRY` (``attempt`` counts from 1)."""
    if out.kind == DONE:
        return DONE_STATUS
    if out.kind == BAD_INPUT:
        return QUARANTINED
    if out.kind in (TRANSIENT, WORKER_LOST) and attempt <= retries:
        return RETRY
    return QUARANTINED if out.kind == WORKER_LOST else FAILED


def final_error(out: Outcome, attempt: int) -> str:
    """The error an input ends with: a lost worker's says how many workers the log took down."""
    if out.kind == WORKER_LOST and attempt > 1:
        return f"lost its worker on all {attempt} tries (the log may crash or exhaust a worker): {out.error}"
    return out.error


def backoff(base_s: float, attempt: int) -> float:
    """Seconds to wait before the try after ``attempt``: doubling from ``base_s``, capped."""
    return min(base_s * 2 ** (attempt - 1), MAX_BACKOFF_S)


def drop_partial_output(local_out: Path | None, rel: str, fmt: str) -> None:
    """Delete the temporary files of input ``rel``'s output that a lost worker left half-written.

    Only a local output root has them: an object store never shows a partial upload.
    """
    if local_out is None:
        return
    for tmp in stale_temps(local_out / output_rel(rel, fmt)):
        tmp.unlink(missing_ok=True)
