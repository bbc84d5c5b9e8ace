"""What ``--salvage`` skipped: damaged byte ranges of a log and the messages they held.

Salvaging readers (``McapSource(salvage=True)``, ``Ros1BagStreamSource``) do not stop at the first
damage: like ``mcap recover`` they skip the damaged region, resynchronise on the next record that
checks out, and go on. Each skipped region is kept as a :class:`Damage` for the summary and for the
``harpnext`` metadata record.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from pipeline.errors import CorruptLogError
from pipeline.sources.containers import SALVAGE_HINT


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

    def add_lost(self, messages: int) -> None:
        """Count ``messages`` more lost here (an index record after a lost chunk says how many)."""
        self.messages_lost = (self.messages_lost or 0) + messages


def add_damage(damage: list[Damage], start: int, end: int, what: str) -> None:
    """Note the skipped region ``[start, end)``: one region, however many resynchronising tries it took."""
    if damage and damage[-1].end == start:
        damage[-1].end = end
    else:
        damage.append(Damage(start, end, what))


class DamagedRecordError(CorruptLogError):
    """A record a streaming reader cannot use; ``reason`` is the bare cause, for the damage list."""

    def __init__(self, message: str, where: str | None = None, *, hint: str | None = None, reason: str = ""):
        super().__init__(message, where, hint=hint)
        self.reason = reason


def damaged_record(path: Path, what: str, offset: int, size: int, messages: int) -> DamagedRecordError:
    """The error for damage at byte ``offset`` of a ``size``-byte file, after ``messages`` read whole."""
    where = f"byte {offset} of {size}"
    return DamagedRecordError(
        f"{path}: {what} at {where}, after {messages} complete messages",
        where,
        hint=SALVAGE_HINT,
        reason=what,
    )


def damage_json(damage: list[Damage]) -> str:
    """The damage list as JSON for a metadata record (start, end, bytes_lost, messages_lost, what)."""
    return json.dumps([{**asdict(d), "bytes_lost": d.bytes_lost} for d in damage])


def damage_total(damage: list[Damage]) -> tuple[int, int | None]:
    """(bytes lost, messages lost or None if any region's count is unknown)."""
    n_bytes = sum(d.bytes_lost for d in damage)
    counts = [d.messages_lost for d in damage]
    return n_bytes, (None if any(c is None for c in counts) else sum(c for c in counts if c is not None))
