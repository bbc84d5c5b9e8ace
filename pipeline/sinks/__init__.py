"""Output sinks: MCAP (every record copied + labelled topics) and Parquet (scan schema)."""

from pipeline.sinks.atomic import AtomicFile, check_output
from pipeline.sinks.base import LabelledScan, Sink, output_format
from pipeline.sinks.mcap_sink import McapSink, labelled_suffix
from pipeline.sinks.parquet_sink import ParquetSink

__all__ = [
    "AtomicFile",
    "LabelledScan",
    "McapSink",
    "ParquetSink",
    "Sink",
    "check_output",
    "labelled_suffix",
    "output_format",
]
