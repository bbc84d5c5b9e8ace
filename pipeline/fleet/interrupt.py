"""What an interrupted fleet (Ctrl-C) kept and what its next run labels again.

Every log that ended before the interruption has its record and its complete output: those are
kept. The logs in flight are dropped by their workers (a local output's temporary file removed, an
object-store upload aborted) and, with the queued ones, labelled again by the same command.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.storage import clean_stale_temps


class FleetInterrupted(KeyboardInterrupt):
    """Ctrl-C during a fleet; ``str()`` says what was kept and what will be labelled again."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


def interrupted(progress: FleetProgress, local_out: Path | None) -> FleetInterrupted:
    """The interruption of a run at ``progress``, once the temporary files left in ``local_out`` are gone."""
    removed = clean_stale_temps(local_out) if local_out is not None else []
    kept = progress.skipped + progress.done
    again = progress.total - progress.finished
    temps = f"; {len(removed)} temporary file(s) removed" if removed else ""
    return FleetInterrupted(
        f"interrupted: {kept} of {progress.total} logs done and kept ({progress.done} labelled in this run); "
        f"{again} not done will be labelled by the same command again{temps}"
    )
