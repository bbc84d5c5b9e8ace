"""Random access to the scans of one split of a dataset written by ``DatasetWriter``.

One row is one scan; a row group may hold several scans (the label job's Parquet sink groups them,
``DatasetWriter`` files and older files hold one scan per row group). The index (which file, row
group and row within it hold scan i) comes from the manifest and the Parquet footers; no point data
is read until a scan is asked for, and then only the row group holding it. The last row group read
is kept, so reading a group's scans in turn reads it once. Parquet files are opened lazily and per
process, so the dataset pickles into ``torch.utils.data.DataLoader`` workers, each of which opens
its own handles.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpnext.data.labelsets import LabelSet, get_labelset
from harpnext.data.layout import MANIFEST_NAME
from harpnext.errors import InputError

POINT_COLUMNS = ("x", "y", "z", "intensity")
_LIST_COLUMNS = ("x", "y", "z", "intensity", "ring", "time", "label", "score")
_MAX_OPEN_FILES = 32


def single_file_manifest(path: Path, split: str) -> dict[str, Any]:
    """A one-file manifest for a scan-schema Parquet file (e.g. ``harpnext label -o scans.parquet``):
    the file is the whole of whichever split is asked for; the label set comes from its footer."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"{path}: cannot read Parquet footer ({exc})") from None
    if meta.get(b"harpnext.schema") != b"harpnext.scan":
        raise InputError(f"{path}: not a Parquet file in the harpnext scan schema")
    labelset = meta.get(b"harpnext.labelset", b"").decode()
    if not labelset:
        raise InputError(f"{path}: the scan file names no label set (harpnext.labelset)")
    return {"labelset": labelset, "splits": {split: {"files": [{"path": path.name}]}}}


def read_manifest(root: Path | str) -> dict[str, Any]:
    """The manifest of a dataset folder; ``InputError`` if it is absent or unreadable."""
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        raise InputError(
            f"{root}: no {MANIFEST_NAME}; not a harpnext dataset (or DatasetWriter.finish was not run)"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict) or "splits" not in manifest or "labelset" not in manifest:
        raise InputError(f"{path}: not a harpnext dataset manifest")
    return manifest


def _flat(column: pa.ChunkedArray) -> np.ndarray | None:
    """Values of a one-row list column as numpy, or None where the list is null."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if arr.null_count:
        return None
    return arr.flatten().to_numpy(zero_copy_only=False)


class ScanDataset:
    """Scans of ``split`` under ``root``. ``ds[i] -> (points (N,4) float32, labels (N,) uint8)``.

    ``root`` is a dataset folder, or one scan-schema Parquet file (the labeller's Parquet output),
    which then serves as every split. Unlabelled scans (e.g. SemanticKITTI test) give labels
    filled with 255 (ignore).
    """

    def __init__(self, root: Path | str, split: str = "train"):
        root = Path(root)
        self.split = split
        if root.is_file():
            self.manifest = single_file_manifest(root, split)
            root = root.parent
        else:
            self.manifest = read_manifest(root)
        self.root = root
        splits = self.manifest["splits"]
        if split not in splits:
            known = ", ".join(sorted(splits)) or "none"
            raise InputError(f"{self.root}: no split {split!r} (splits: {known})")
        try:
            self.labelset: LabelSet = get_labelset(self.manifest["labelset"])
        except KeyError as exc:
            raise InputError(str(exc.args[0])) from None
        self.files: list[str] = [entry["path"] for entry in splits[split]["files"]]
        #: per file, the first row (scan) of each row group, then the file's row count
        self._group_starts = [self._group_offsets(p) for p in self.files]
        counts = [int(starts[-1]) for starts in self._group_starts]
        self._offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)
        self._handles: OrderedDict[int, pq.ParquetFile] = OrderedDict()
        self._last: tuple[tuple[int, int, tuple[str, ...] | None], pa.Table] | None = None
        self._pid = os.getpid()

    def _group_offsets(self, relative: str) -> np.ndarray:
        """First row of each row group of one file, then its row count, from its footer."""
        path = self.root / relative
        try:
            meta = pq.read_metadata(path)
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"{path}: cannot read Parquet footer ({exc})") from None
        rows = [meta.row_group(g).num_rows for g in range(meta.num_row_groups)]
        return np.concatenate([[0], np.cumsum(rows, dtype=np.int64)]).astype(np.int64)

    # -- pickling: drop open handles; each process (DataLoader worker) opens its own
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_handles"] = OrderedDict()
        state["_last"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._pid = os.getpid()

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def _locate(self, index: int) -> tuple[int, int, int]:
        n = len(self)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"scan index {index} out of range for split {self.split!r} of {n} scans")
        f = int(np.searchsorted(self._offsets, i, side="right") - 1)
        row = i - int(self._offsets[f])
        starts = self._group_starts[f]
        group = int(np.searchsorted(starts, row, side="right") - 1)
        return f, group, row - int(starts[group])

    def locate(self, index: int) -> tuple[str, int, int]:
        """(file relative to root, row group, row within that group) holding scan ``index``."""
        f, group, row = self._locate(index)
        return self.files[f], group, row

    def _file(self, f: int) -> pq.ParquetFile:
        if self._pid != os.getpid():  # forked worker: never share the parent's file handles
            self._handles = OrderedDict()
            self._last = None
            self._pid = os.getpid()
        handle = self._handles.get(f)
        if handle is None:
            path = self.root / self.files[f]
            try:
                handle = pq.ParquetFile(path)
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"{path}: cannot open ({exc})") from None
            self._handles[f] = handle
            while len(self._handles) > _MAX_OPEN_FILES:
                _, old = self._handles.popitem(last=False)
                old.close()
        else:
            self._handles.move_to_end(f)
        return handle

    def _read(self, index: int, columns: list[str] | None) -> pa.Table:
        """The one-row table of scan ``index`` (a zero-copy slice of its row group)."""
        f, group, row = self._locate(index)
        key = (f, group, None if columns is None else tuple(columns))
        if self._last is not None and self._last[0] == key and self._pid == os.getpid():
            table = self._last[1]
        else:
            try:
                table = self._file(f).read_row_group(group, columns=columns)
            except (OSError, pa.ArrowException) as exc:
                raise InputError(
                    f"{self.root / self.files[f]}: cannot read row group {group} ({exc})"
                ) from None
            self._last = (key, table)
        return table.slice(row, 1)

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        table = self._read(index, [*POINT_COLUMNS, "label"])
        cols: list[np.ndarray] = []
        for name in POINT_COLUMNS:
            col = _flat(table.column(name))
            if col is None:
                raise InputError(f"{self.root}: scan {index} has a null {name} column")
            cols.append(col)
        points = np.empty((cols[0].shape[0], 4), dtype=np.float32)
        for k, col in enumerate(cols):
            points[:, k] = col
        labels = _flat(table.column("label"))
        if labels is None:
            labels = np.full(points.shape[0], self.labelset.ignore_index, dtype=np.uint8)
        return points, labels

    def read_scan(self, index: int) -> dict[str, Any]:
        """Every column of scan ``index``: scalars as Python values, per-point lists as numpy arrays
        (None where null), ``pose`` as a (4,4) float64 array or None, plus ``points`` (N,4)."""
        table = self._read(index, None)
        out: dict[str, Any] = {}
        for name in table.column_names:
            if name in _LIST_COLUMNS:
                out[name] = _flat(table.column(name))
            elif name == "pose":
                value = table.column(name)[0].as_py()
                out[name] = None if value is None else np.asarray(value, dtype=np.float64).reshape(4, 4)
            else:
                out[name] = table.column(name)[0].as_py()
        out["points"] = np.stack([out[c] for c in POINT_COLUMNS], axis=1).astype(np.float32, copy=False)
        return out

    def close(self) -> None:
        """Close the open file handles (they reopen on the next read)."""
        for handle in self._handles.values():
            handle.close()
        self._handles.clear()
        self._last = None

    def __repr__(self) -> str:
        return (
            f"ScanDataset({str(self.root)!r}, split={self.split!r}: {len(self)} scans in "
            f"{len(self.files)} files, labelset={self.labelset.name})"
        )
