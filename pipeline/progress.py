"""The one progress display of the commands: a rich bar on stderr when it is a terminal, plain lines
otherwise, nothing but warnings when quiet.

``train``, ``label``, ``convert``, ``evaluate`` and ``synth`` all show their progress through
:class:`ProgressBar`; the library reports progress through callbacks and this module decides what
the user sees.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from types import TracebackType
from typing import Any


class ProgressBar:
    """One task's bar on stderr.

    ``show`` forces the bar on or off; by default it is shown when stderr is a terminal and not
    ``quiet``. ``count`` shows ``done/total`` (else a percentage, for fractional totals); ``extra``
    are further rich text-column templates (e.g. ``"{task.fields[rate]:.1f} scans/s"``) whose
    ``fields`` start at the given values. :meth:`print` writes a line above the bar (or to stderr
    without one) unless quiet; :meth:`warn` always writes.
    """

    def __init__(
        self,
        description: str,
        total: float | None = None,
        *,
        quiet: bool = False,
        show: bool | None = None,
        count: bool = True,
        extra: Sequence[str] = (),
        fields: dict[str, Any] | None = None,
        transient: bool = True,
    ) -> None:
        self.quiet = quiet
        self._bar: Any = None
        self._task: Any = None
        self._fields = dict(fields or {})
        if show is None:
            show = not quiet and sys.stderr.isatty()
        if not show:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeRemainingColumn,
        )

        self._bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn() if count else TaskProgressColumn(),
            *(TextColumn(template) for template in extra),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=transient,
        )
        self._bar.start()
        self.start(description, total)

    @property
    def active(self) -> bool:
        """True while a bar is on screen."""
        return self._bar is not None

    def start(self, description: str, total: float | None) -> None:
        """Replace the task on the bar with a new one (e.g. the next epoch)."""
        if self._bar is None:
            return
        if self._task is not None:
            self._bar.remove_task(self._task)
        self._task = self._bar.add_task(description, total=total, **self._fields)

    def advance(self, n: float = 1, **fields: Any) -> None:
        """Move the bar on by ``n``, updating text fields."""
        if self._bar is not None:
            self._bar.update(self._task, advance=n, **fields)

    def update(self, completed: float | None = None, **fields: Any) -> None:
        """Set how much is done (and text fields)."""
        if self._bar is not None:
            extra = {} if completed is None else {"completed": completed}
            self._bar.update(self._task, **extra, **fields)

    def print(self, text: str) -> None:
        """A line above the bar, or on stderr; nothing when quiet."""
        if not self.quiet:
            self._write(text)

    def warn(self, text: str) -> None:
        """A warning line, quiet or not."""
        self._write(f"warning: {text}")

    def _write(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Take the bar off the screen (idempotent)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
