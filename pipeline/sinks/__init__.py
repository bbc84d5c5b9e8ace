"""Output sinks: MCAP (every record copied + labelled topics) and Parquet (scan schema)."""
from .atomic import AtomicFile, check_output
from .base import LabelledScan, Sink, output_format
from .mcap_sink import McapSink, labelled_suffix
from .parquet_sink import ParquetSink

__all__ = ["AtomicFile", "check_output", "LabelledScan", "Sink", "output_format", "McapSink", "ParquetSink",
           "labelled_suffix"]
