"""Score the ``label`` column of a scan-schema Parquet (``harpnext label -o x.parquet``) against a
ground truth: another scan-schema Parquet or a dataset folder holding the same scans.

Scans are paired by header stamp (``timestamp_ns``) and point count; no network runs.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from harpnext.data import ScanDataset
from harpnext.errors import InputError


def _truth_index(truth: Path) -> dict[int, tuple[ScanDataset, int]]:
    if truth.is_dir():
        from harpnext.data.reader import read_manifest

        splits = sorted(read_manifest(truth)["splits"])
        sets = [ScanDataset(truth, s) for s in splits]
    else:
        sets = [ScanDataset(truth, "all")]
    index: dict[int, tuple[ScanDataset, int]] = {}
    for ds in sets:
        for i in range(len(ds)):
            stamp = ds._read(i, ["timestamp_ns"]).column("timestamp_ns")[0].as_py()
            index[int(stamp)] = (ds, i)
    return index


def parquet_label_pairs(
    pred: Path, truth: Path, unpaired: list[int]
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(predicted labels, true labels) per scan of ``pred`` that ``truth`` holds too."""
    predicted = ScanDataset(pred, "all")
    index = _truth_index(truth)
    if index and next(iter(index.values()))[0].labelset.name != predicted.labelset.name:
        raise InputError(f"{pred} and {truth} use different label sets")
    for i in range(len(predicted)):
        scan = predicted.read_scan(i)
        hit = index.get(int(scan["timestamp_ns"]))
        if hit is None or scan["label"] is None:
            unpaired.append(i)
            continue
        _, labels = hit[0][hit[1]]
        if labels.shape[0] != scan["label"].shape[0]:
            unpaired.append(i)
            continue
        yield scan["label"], labels
