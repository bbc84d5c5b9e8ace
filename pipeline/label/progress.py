"""The label job's progress bar: the fraction of the log read, scans labelled, scans/s and the ETA."""

from __future__ import annotations

from pipeline.progress import ProgressBar


class _Progress:
    """The label job's bar (``pipeline.progress``): fraction of the log read, scans, scans/s, ETA."""

    def __init__(self, enabled: bool):
        self.bar = ProgressBar(
            "labelling",
            1.0,
            show=enabled,
            count=False,
            extra=("{task.fields[scans]} scans, {task.fields[rate]:.1f} scans/s", "ETA"),
            fields={"scans": 0, "rate": 0.0},
            transient=False,
        )

    def print(self, text: str) -> None:
        """A line above the bar, or on stderr."""
        self.bar.print(text)

    def update(self, fraction: float | None, scans: int, elapsed: float) -> None:
        self.bar.update(fraction, scans=scans, rate=scans / elapsed if elapsed > 0 else 0.0)

    def close(self) -> None:
        self.bar.close()
