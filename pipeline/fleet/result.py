"""What labelling one log produced: the fields a worker's outcome carries and the manifest record keeps."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any


@dataclass(kw_only=True)
class LogResult:
    """The output and the work of one log (plain data: it crosses process and Ray boundaries).

    Keyword-only, so the dataclasses built on it keep their own positional fields first.
    """

    output: str = ""
    scans: int = 0
    points: int = 0
    seconds: float = 0.0
    worker: str = ""
    device: str = ""
    node: str = ""  # the Ray node id the log was labelled on ("" on the local engine)
    error: str = ""
    class_counts: list[int] = field(default_factory=list)  # by class id, 256 long, for the report
    review: list[list[Any]] = field(default_factory=list)  # [[mean score, topic, log time ns], ...]

    def result_fields(self) -> dict[str, Any]:
        """These fields by name (the values themselves, not copies), to build another ``LogResult``."""
        return {f.name: getattr(self, f.name) for f in fields(LogResult)}
