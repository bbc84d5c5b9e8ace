"""What ``harpnext train`` shows of a run while it trains: a bar per epoch, or plain log lines."""

from __future__ import annotations

import sys
from typing import Any

import typer

from pipeline.progress import ProgressBar


class TrainDisplay:
    """What ``harpnext train`` shows of a run (a ``harpnext.train.loop.TrainReporter``): a bar per
    epoch on a terminal, else a line every ``log_every`` iterations (default 10); a line per epoch;
    notes; nothing but warnings with ``--quiet``."""

    def __init__(self, quiet: bool, log_every: int) -> None:
        self.quiet = quiet
        self.bar: ProgressBar | None = None
        self.log_every = log_every or (0 if sys.stderr.isatty() else 10)

    def _display(self, description: str, total: int) -> ProgressBar:
        if self.bar is None:
            self.bar = ProgressBar(
                description,
                total,
                quiet=self.quiet,
                extra=("{task.fields[info]}",),
                fields={"info": ""},
                transient=False,
            )
        else:
            self.bar.start(description, total)
        return self.bar

    def note(self, message: str) -> None:
        if not self.quiet:
            typer.echo(f"note: {message}", err=True)

    def epoch_started(self, epoch: int, epochs: int, batches: int) -> None:
        self._display(f"epoch {epoch}/{epochs}", batches)

    def iteration(self, epoch: int, index: int, batches: int, loss: float, lr: float) -> None:
        if self.bar is None:  # epoch_started comes first
            return
        info = f"loss {loss:.3f} lr {lr:.2e}"
        if self.bar.active:
            self.bar.advance(info=info)
        elif self.log_every and (index + 1) % self.log_every == 0:
            self.bar.print(f"epoch {epoch} iter {index + 1}/{batches} {info}")

    def epoch_finished(self, record: dict[str, Any], epochs: int) -> None:
        from harpnext.train.loop import epoch_summary

        if self.bar is not None:
            self.bar.print(epoch_summary(record, epochs))
        elif not self.quiet:
            typer.echo(epoch_summary(record, epochs), err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
