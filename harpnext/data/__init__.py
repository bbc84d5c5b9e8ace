"""The dataset on disk: Parquet files of labelled scans (one row per scan) plus a manifest.

``DatasetWriter`` writes ``root/<split>/<sequence>.parquet`` and ``root/manifest.json``;
``ScanDataset`` reads scan i of a split without loading the others.
"""

from harpnext.data.layout import MANIFEST_NAME
from harpnext.data.reader import ScanDataset, read_manifest
from harpnext.data.writer import DatasetWriter, SequenceWriter

__all__ = ["MANIFEST_NAME", "DatasetWriter", "ScanDataset", "SequenceWriter", "read_manifest"]
