"""Write a dataset on disk: one Parquet file per (split, sequence), one row per scan, plus a manifest.

This writer puts each scan in its own row group (readers accept several scans per row group too).

Each sequence file is written to a temporary file beside its target and renamed into place when the
sequence closes, so a file that exists is complete; this is what makes converters resumable. Several
processes may write different sequences of the same root at once; ``finish`` then builds the manifest
from the footers of every finished file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpnext.atomic import atomic_target, stale_temps, write_text_atomic
from harpnext.data.labelsets import LabelSet, get_labelset
from harpnext.data.layout import (
    DATASET_FORMAT,
    DATASET_FORMAT_VERSION,
    MANIFEST_NAME,
    META_DATASET,
    META_SEQUENCE,
    META_SPLIT,
    META_STATS,
    check_name,
    sequence_path,
)
from harpnext.data.scan_schema import SCHEMA_VERSION, scan_schema
from harpnext.data.scan_table import scan_table
from harpnext.data.stats import SequenceStats
from harpnext.errors import InputError

# Dictionary-encode only the repeated scalar strings; per-point lists gain nothing from it.
_DICTIONARY_COLUMNS = ["dataset", "sequence", "frame_id", "topic"]
_STAT_COLUMNS = ["frame_index", "timestamp_ns"]


def _checked_points(where: str, points: np.ndarray) -> np.ndarray:
    """``points`` as a non-empty, finite (N, 4) float32 array; ``InputError`` otherwise."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise InputError(f"{where}: points must be (N, 4), got shape {pts.shape}")
    if pts.shape[0] == 0:
        raise InputError(f"{where}: empty scan")
    pts = pts.astype(np.float32, copy=False)
    if not np.isfinite(pts).all():
        raise InputError(f"{where}: points contain NaN or inf")
    return pts


def _checked_pose(where: str, pose: np.ndarray) -> np.ndarray:
    """``pose`` as a finite 4x4 float64 matrix; ``InputError`` otherwise."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InputError(f"{where}: pose must be a finite 4x4 matrix")
    return pose


class SequenceWriter:
    """Appends scans of one sequence; each ``add`` writes one row group.

    Made by ``DatasetWriter.sequence``."""

    def __init__(
        self,
        writer: pq.ParquetWriter,
        schema: pa.Schema,
        labelset: LabelSet,
        dataset: str,
        sequence: str,
    ):
        self._writer = writer
        self._schema = schema
        self._labelset = labelset
        self._dataset = dataset
        self._sequence = sequence
        self.stats = SequenceStats(labelset.num_classes)
        #: extra string key/values stored in the file's Parquet footer when the sequence closes
        self.metadata: dict[str, str] = {}

    def __len__(self) -> int:
        return self.stats.scans

    def add(
        self,
        *,
        frame_index: int,
        timestamp_ns: int,
        frame_id: str,
        points: np.ndarray,
        labels: np.ndarray | None = None,
        ring: np.ndarray | None = None,
        time: np.ndarray | None = None,
        pose: np.ndarray | None = None,
        topic: str | None = None,
        log_time_ns: int | None = None,
    ) -> None:
        """Append one scan. ``points`` (N,4) x,y,z,intensity; ``labels`` (N,) class ids, 255 = ignore;
        ``topic`` and ``log_time_ns`` where the scan came from a log (e.g. annotated exports).

        Raises ``InputError`` for empty scans, non-finite values, mismatched lengths or out-of-range labels.
        """
        where = f"{self._sequence} frame {frame_index}"
        pts = _checked_points(where, points)
        n = pts.shape[0]
        counts = None
        if labels is not None:
            labels, counts = self._checked_labels(where, labels, n)
        if ring is not None:
            ring = self._check_len(where, "ring", ring, n).astype(np.uint16, copy=False)
        if time is not None:
            time = self._check_len(where, "time", time, n).astype(np.float32, copy=False)
        if pose is not None:
            pose = _checked_pose(where, pose)
        table = scan_table(
            self._schema,
            dataset=self._dataset,
            sequence=self._sequence,
            frame_index=frame_index,
            timestamp_ns=timestamp_ns,
            frame_id=frame_id,
            points=pts,
            pose=pose,
            ring=ring,
            time=time,
            labels=labels,
            topic=topic,
            log_time_ns=log_time_ns,
        )
        self._writer.write_table(table)
        self.stats.add(n, counts)

    def _checked_labels(self, where: str, labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``labels`` as uint8 class ids and their 256-bin histogram; ``InputError`` for a wrong
        length, non-integer ids, or ids beyond the label set other than 255 (ignore)."""
        labels = self._check_len(where, "labels", labels, n)
        if labels.dtype != np.uint8:
            if not np.issubdtype(labels.dtype, np.integer) or labels.min() < 0 or labels.max() > 255:
                raise InputError(f"{where}: labels must be integer class ids 0..255")
            labels = labels.astype(np.uint8)
        counts = np.bincount(labels, minlength=256)
        bad = counts[self._labelset.num_classes : 255].sum()
        if bad:
            raise InputError(f"{where}: {bad} labels outside 0..{self._labelset.num_classes - 1} and 255")
        return labels, counts

    @staticmethod
    def _check_len(where: str, name: str, values: np.ndarray, n: int) -> np.ndarray:
        arr = np.asarray(values)
        if arr.shape != (n,):
            raise InputError(f"{where}: {name} has shape {arr.shape}, expected ({n},) to match the points")
        return arr


class DatasetWriter:
    """Writes ``root/<split>/<sequence>.parquet`` files and ``root/manifest.json``.

    ``labelset`` names the class set of the labels (``nuscenes16``, ``semantickitti19``); ``dataset`` is
    the value of the ``dataset`` column (``nuscenes``, ``semantickitti``, ``synth``...).
    """

    def __init__(self, root: Path | str, labelset: str, dataset: str, compression: str = "zstd"):
        self.root = Path(root)
        try:
            self.labelset = get_labelset(labelset)
        except KeyError as exc:
            raise InputError(str(exc.args[0])) from None
        self.dataset = str(dataset)
        self.compression = compression
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"dataset root {self.root} exists and is not a folder")
        manifest = self.root / MANIFEST_NAME
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text()).get("labelset")
            except (OSError, ValueError):
                old = None
            if old is not None and old != self.labelset.name:
                raise InputError(f"{self.root} holds a {old} dataset; cannot add {self.labelset.name} scans")
        self._schema_cache: dict[tuple[str, str], pa.Schema] = {}

    def path(self, split: str, sequence: str) -> Path:
        """Where the file of (split, sequence) goes."""
        return sequence_path(self.root, split, sequence)

    def has_sequence(self, split: str, sequence: str) -> bool:
        """True if this sequence was finished before (its file exists; files exist only when complete)."""
        return self.path(split, sequence).is_file()

    def _schema(self, split: str, sequence: str) -> pa.Schema:
        return scan_schema(
            labelset=self.labelset.name,
            extra_metadata={META_DATASET: self.dataset, META_SPLIT: split, META_SEQUENCE: sequence},
        )

    @contextmanager
    def sequence(self, split: str, sequence: str) -> Iterator[SequenceWriter]:
        """Write one sequence file atomically: it appears only if the ``with`` block ends without error.

        An existing file of the same sequence is replaced (check ``has_sequence`` first to resume).
        """
        target = self.path(split, sequence)
        target.parent.mkdir(parents=True, exist_ok=True)
        for old in stale_temps(target):  # left by a killed run of this same sequence
            old.unlink(missing_ok=True)
        schema = self._schema(split, sequence)
        with atomic_target(target) as tmp:
            writer = pq.ParquetWriter(
                tmp,
                schema,
                compression=self.compression,
                use_dictionary=_DICTIONARY_COLUMNS,
                write_statistics=_STAT_COLUMNS,
            )
            seq = SequenceWriter(writer, schema, self.labelset, self.dataset, sequence)
            try:
                yield seq
                writer.add_key_value_metadata(
                    {
                        **{str(k): str(v) for k, v in seq.metadata.items()},
                        META_STATS: seq.stats.to_json(),
                    }
                )
            finally:
                writer.close()

    def finish(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write ``manifest.json`` from the footers of every finished file under root; return it.

        ``extra`` (JSON-serialisable) is stored under the manifest's ``"extra"`` key, e.g. a converter's
        summary of skipped scans.
        """
        manifest = build_manifest(self.root, self.labelset, self.dataset)
        if extra:
            manifest["extra"] = extra
        self.root.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.root / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")
        return manifest


def read_file_stats(path: Path, labelset: LabelSet) -> tuple[SequenceStats, int]:
    """Stats and scan (row) count of one finished sequence file, from its footer only.

    One row is one scan; ``DatasetWriter`` writes one scan per row group, but a file with several
    scans per row group (e.g. the label job's Parquet output) is just as valid."""
    try:
        meta = pq.read_metadata(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc})") from None
    kv = meta.metadata or {}
    found = kv.get(b"harpnext.labelset", b"").decode()
    if found != labelset.name:
        raise InputError(f"{path}: label set {found or 'none'} does not match the dataset's {labelset.name}")
    raw = kv.get(META_STATS.encode())
    if raw is None:
        raise InputError(f"{path}: no {META_STATS} footer metadata; not written by DatasetWriter")
    stats = SequenceStats.from_json(raw, labelset.num_classes)
    if stats.scans != meta.num_rows:
        raise InputError(f"{path}: footer says {stats.scans} scans but the file has {meta.num_rows} rows")
    return stats, meta.num_rows


def _split_dirs(root: Path) -> list[Path]:
    """The split folders of a dataset root (not hidden), sorted; none when root is no folder."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def _split_manifest(split_dir: Path, labelset: LabelSet) -> tuple[SequenceStats, dict[str, Any]] | None:
    """The summed stats and the manifest entry of one split folder; None when it holds no file."""
    files = sorted(split_dir.glob("*.parquet"))
    if not files:
        return None
    split_stats = SequenceStats(labelset.num_classes)
    entries = []
    for path in files:
        if path.name.startswith("."):
            continue
        stats, _ = read_file_stats(path, labelset)
        split_stats.merge(stats)
        entries.append(
            {
                "path": f"{split_dir.name}/{path.name}",
                "sequence": path.stem,
                "scans": stats.scans,
                "points": stats.points,
                "labelled_scans": stats.labelled_scans,
            }
        )
    return split_stats, {
        "scans": split_stats.scans,
        "points": split_stats.points,
        "labelled_scans": split_stats.labelled_scans,
        "sequences": len(entries),
        "files": entries,
        "histogram": split_stats.histogram_dict(labelset.class_names),
        "ignored": split_stats.ignored,
    }


def build_manifest(root: Path, labelset: LabelSet, dataset: str) -> dict[str, Any]:
    """The manifest of every ``root/<split>/*.parquet`` file (footers only, no point data read)."""
    splits: dict[str, Any] = {}
    total = SequenceStats(labelset.num_classes)
    for split_dir in _split_dirs(root):
        found = _split_manifest(split_dir, labelset)
        if found is None:
            continue
        split_stats, entry = found
        splits[split_dir.name] = entry
        total.merge(split_stats)
    return {
        "format": DATASET_FORMAT,
        "format_version": DATASET_FORMAT_VERSION,
        "schema": "harpnext.scan",
        "schema_version": SCHEMA_VERSION,
        "dataset": dataset,
        "labelset": labelset.name,
        "class_names": list(labelset.class_names),
        "ignore_index": labelset.ignore_index,
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "splits": splits,
        "scans": total.scans,
        "points": total.points,
        "histogram": total.histogram_dict(labelset.class_names),
        "ignored": total.ignored,
    }


__all__ = ["DatasetWriter", "SequenceWriter", "build_manifest", "check_name", "read_file_stats"]
