"""The source interface: a log opened read-only, read once front to back as records.

Implementations live beside it (``mcap_source``, ``rosbag_source``, ``ros1_stream``);
``pipeline.sources.factory.open_source`` picks one for a path.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, Self

from pipeline.records import Record


class Source(Protocol):
    """A log opened read-only. ``records()`` is a one-pass iterator in log order."""

    path: Path
    container: str  # "mcap" | "ros1-bag" | "ros2-bag"
    profile: str  # MCAP profile ("ros1", "ros2", "" ...)
    library: str

    def records(self) -> Iterator[Record]: ...

    def progress(self) -> float | None:
        """Fraction of the log consumed so far (0..1), or None if unknown."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


class ClosingSource:
    """What every source does alike: ``with source:`` closes it on the way out.

    ``close`` does nothing here; a source that holds a file or a reader closes it in its own.
    """

    def close(self) -> None:
        """Release what the source holds (nothing here)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
