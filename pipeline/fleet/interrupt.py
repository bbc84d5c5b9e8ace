"""What an interrupted fleet (Ctrl-C) kept and what its next run labels again.

Every log that ended before the interruption has its record and its complete output: those are
kept. The logs in flight are dropped by their workers (a local output's temporary file removed, an
object-store upload aborted; what a killed worker left is removed by the driver) and, with the
queued ones, labelled again by the same command.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.storage import Store, abort_stale_uploads, clean_stale_temps


class FleetInterrupted(KeyboardInterrupt):
    """Ctrl-C during a fleet; ``str()`` says what was kept and what will be labelled again."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


def interrupted(progress: FleetProgress, store: Store, local_out: Path | None) -> FleetInterrupted:
    """The interruption of a run at ``progress``, once what its workers left half-written is gone.

    That is the temporary files in a local ``OUT``, or the multipart uploads open under an S3 one.
    """
    removed = len(clean_stale_temps(local_out)) if local_out is not None else 0
    removed += abort_stale_uploads(store)
    kept = progress.skipped + progress.done
    again = progress.total - progress.finished
    temps = f"; {removed} temporary file(s) or upload(s) removed" if removed else ""
    return FleetInterrupted(
        f"interrupted: {kept} of {progress.total} logs done and kept ({progress.done} labelled in this run); "
        f"{again} not done will be labelled by the same command again{temps}"
    )
