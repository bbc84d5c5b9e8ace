"""Names and keys of the dataset folder layout: ``root/<split>/<sequence>.parquet`` + ``manifest.json``."""

from __future__ import annotations

import re
from pathlib import Path

from harpnext.errors import InputError

MANIFEST_NAME = "manifest.json"
DATASET_FORMAT = "harpnext.dataset"
DATASET_FORMAT_VERSION = 1

# Keys of the per-file Parquet footer metadata (written when a sequence file is closed).
META_DATASET = "harpnext.dataset"
META_SPLIT = "harpnext.split"
META_SEQUENCE = "harpnext.sequence"
META_STATS = "harpnext.stats"

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


def check_name(kind: str, name: str) -> str:
    """A split or sequence name must be a plain file name (no separators, not hidden)."""
    if not isinstance(name, str) or not _NAME.match(name) or name.endswith(".parquet"):
        raise InputError(f"invalid {kind} name {name!r}: use letters, digits, '_', '-', '.'")
    return name


def sequence_path(root: Path, split: str, sequence: str) -> Path:
    return root / check_name("split", split) / f"{check_name('sequence', sequence)}.parquet"
