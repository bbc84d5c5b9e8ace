"""The sink interface, the labelled scan it receives, and the output format picked by file suffix."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from harpnext.errors import InputError
from pipeline.pointcloud import Cloud, Codec
from pipeline.records import MessageRecord, Record

SUFFIXES = {".mcap": "mcap", ".parquet": "parquet"}
#: every output format; the folder ones (benchmark submission layouts) are chosen with --format
FORMATS = ("mcap", "parquet", "semantickitti", "nuscenes-lidarseg")
FOLDER_FORMATS = ("semantickitti", "nuscenes-lidarseg")


@dataclass
class LabelledScan:
    """One labelled cloud: its source message, decoded cloud and codec, model input and result."""

    record: MessageRecord
    cloud: Cloud
    codec: Codec
    points: np.ndarray  # (N,4) float32 x, y, z, intensity in the preset's scale
    labels: np.ndarray  # (N,) uint8, 255 = ignore
    scores: np.ndarray  # (N,) float32
    frame_index: int  # index of the scan within its topic
    entropy: np.ndarray | None = None  # (N,) float32 normalised entropy (--uncertainty), else None
    mean_score: float | None = None  # over labelled points (pipeline/uncertainty.py)
    low_score_share: float | None = None


class Sink(Protocol):
    """Receives every record (``copy``) and every labelled scan (``add_scan``) in log order."""

    path: Path
    labelled_topics: dict[str, str]  # input topic -> the topic its labelled clouds went to ({} if none)

    @property
    def messages(self) -> int:
        """Messages (MCAP) or rows (Parquet) written so far (read-only: ParquetSink counts rows)."""
        ...

    def copy(self, record: Record) -> None: ...

    def add_scan(self, scan: LabelledScan) -> None: ...

    def commit(self, metadata: dict[str, str]) -> None:
        """Finish and move the file into place; ``metadata`` is the ``harpnext`` record."""
        ...

    def abort(self) -> None: ...


def output_format(path: str | Path, fmt: str | None = None) -> str:
    """The output format: ``fmt`` when given (one of FORMATS), else 'mcap' or 'parquet' by suffix."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise InputError(f"unknown output format {fmt!r}; choose {', '.join(FORMATS)}")
        if fmt in SUFFIXES.values() and Path(path).suffix.lower() != f".{fmt}":
            raise InputError(f"{path}: a {fmt} output must end in .{fmt}")
        return fmt
    found = SUFFIXES.get(Path(path).suffix.lower())
    if found is None:
        raise InputError(
            f"{path}: output must end in .mcap or .parquet, or pass --format semantickitti / "
            "nuscenes-lidarseg for a benchmark submission folder"
        )
    return found
