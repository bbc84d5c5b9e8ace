"""The dataset on disk: Parquet files of labelled scans (one row per scan) plus a manifest.

``DatasetWriter`` writes ``root/<split>/<sequence>.parquet`` and ``root/manifest.json``;
``ScanDataset`` reads scan i of a split without loading the others.

The reader and writer load on first use, so that code which only needs the label sets
(``harpnext.data.labelsets``: an MCAP label job, say) does not import pyarrow (~29 MiB resident).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from harpnext.data.layout import MANIFEST_NAME

if TYPE_CHECKING:
    from harpnext.data.reader import ScanDataset, read_manifest
    from harpnext.data.writer import DatasetWriter, SequenceWriter

_LAZY = {
    "ScanDataset": "harpnext.data.reader",
    "read_manifest": "harpnext.data.reader",
    "DatasetWriter": "harpnext.data.writer",
    "SequenceWriter": "harpnext.data.writer",
}

__all__ = ["MANIFEST_NAME", "DatasetWriter", "ScanDataset", "SequenceWriter", "read_manifest"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
