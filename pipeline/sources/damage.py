"""What ``--salvage`` skipped: damaged byte ranges of a log and the messages they held.

Salvaging readers (``McapSource(salvage=True)``, ``Ros1BagStreamSource``) do not stop at the first
damage: like ``mcap recover`` they skip the damaged region, resynchronise on the next record that
checks out, and go on. Each skipped region is kept as a :class:`Damage` for the summary and for the
``harpnext`` metadata record.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass


@dataclass
class Damage:
    """One skipped region ``[start, end)`` of the file; ``messages_lost`` None where unknown."""

    start: int
    end: int
    what: str
    messages_lost: int | None = None

    @property
    def bytes_lost(self) -> int:
        return self.end - self.start

    def describe(self) -> str:
        lost = "an unknown number of" if self.messages_lost is None else str(self.messages_lost)
        return f"bytes {self.start}-{self.end} ({self.bytes_lost} bytes, {lost} messages): {self.what}"


def damage_json(damage: list[Damage]) -> str:
    """The damage list as JSON for a metadata record (start, end, bytes_lost, messages_lost, what)."""
    return json.dumps([{**asdict(d), "bytes_lost": d.bytes_lost} for d in damage])


def damage_total(damage: list[Damage]) -> tuple[int, int | None]:
    """(bytes lost, messages lost or None if any region's count is unknown)."""
    n_bytes = sum(d.bytes_lost for d in damage)
    counts = [d.messages_lost for d in damage]
    return n_bytes, (None if any(c is None for c in counts) else sum(c for c in counts if c is not None))
