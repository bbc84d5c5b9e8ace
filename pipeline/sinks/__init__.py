"""Output sinks: MCAP (every record copied + labelled topics) and Parquet (scan schema).

``open_sink`` (``pipeline.sinks.factory``) builds the sink for an output format, folder layouts included.

``ParquetSink`` loads on first use, so that an MCAP job does not import pyarrow.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pipeline.sinks.atomic import AtomicFile, check_output
from pipeline.sinks.base import LabelledScan, Sink, output_format
from pipeline.sinks.factory import open_sink
from pipeline.sinks.mcap_sink import McapSink, labelled_suffix

if TYPE_CHECKING:
    from pipeline.sinks.parquet_sink import ParquetSink

__all__ = [
    "AtomicFile",
    "LabelledScan",
    "McapSink",
    "ParquetSink",
    "Sink",
    "check_output",
    "labelled_suffix",
    "open_sink",
    "output_format",
]


def __getattr__(name: str) -> Any:
    if name == "ParquetSink":
        from pipeline.sinks.parquet_sink import ParquetSink

        return ParquetSink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
