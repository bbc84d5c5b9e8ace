"""``harpnext convert annotations``: annotated scans back into a dataset in the scan schema.

Reads what annotators return for scans exported by ``harpnext export scans`` (PCD files with their
``label`` field edited, in any PCD encoding, and Segments.ai segmentation labels; see
:mod:`pipeline.convert.annotation_sources` for which file counts) and writes one row per scan, every
point in its exported order, into ``OUT/<split>/<log>__<topic>.parquet``. Each row keeps the scan's
identity: ``dataset`` = source log, ``topic``, ``log_time_ns``, header stamp, sensor frame and pose
where the export knew them. Unlabelled points stay 255 (ignore). The intensity goes back to the
training scale through the scale the label job applied (kept in ``review.json``).

Every file is checked before anything is written: a point count or order that differs from the
export, label ids outside the class set, a file of no export, a truncated file: each is one line
naming the file, and the conversion stops (``skip_bad`` leaves those files out and goes on).
Converting again into the same dataset adds the new scans to their sequences; a scan already there
is replaced only by a newer file (``harpnext.annotations`` in each file's footer records which file
each row came from), and every such choice is noted.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq

from harpnext.data import DatasetWriter
from harpnext.data.labelsets import LabelSet, get_labelset
from harpnext.errors import InputError, UnknownNameError
from harpnext.presets import PRESETS
from pipeline.convert.annotation_sources import (
    REVIEW_FILE,
    Returned,
    ScanRef,
    choose_returns,
    read_identities,
)
from pipeline.convert.pcd_labels import class_ids, read_pcd_cloud
from pipeline.convert.segments_ai import CATEGORIES_FILE, category_classes, label_class_ids, load_json
from pipeline.review.scan_identity import labels_digest, order_problem

if TYPE_CHECKING:
    from harpnext.data.writer import SequenceWriter

META_ANNOTATIONS = "harpnext.annotations"
DATASET_NAME = "annotations"


@dataclass
class AnnotatedScan:
    """One annotated scan ready for the writer: identity, points (N, 4) and class ids (N,)."""

    ref: ScanRef
    points: np.ndarray
    labels: np.ndarray
    source: dict[str, Any]  # which file it came from (kept in the footer)

    @property
    def sequence(self) -> str:
        return sequence_name(self.ref.log, self.ref.topic)


@dataclass
class AnnotationsSummary:
    """What a conversion did: scans added, replaced and kept, notes, and the dataset's manifest."""

    output: Path
    added: int = 0
    replaced: int = 0
    unchanged: int = 0
    skipped: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    sequences: list[str] = field(default_factory=list)
    manifest: dict[str, Any] = field(default_factory=dict)

    def text(self) -> str:
        """The end-of-run summary: scans added, replaced and unchanged, and the dataset's size."""
        total = self.manifest.get("scans", 0)
        line = (
            f"annotations -> {self.output}: {self.added} scans added, {self.replaced} replaced by newer "
            f"files, {self.unchanged} already there; the dataset holds {total} scans"
        )
        return line + (f" ({len(self.skipped)} files left out)" if self.skipped else "")


def sequence_name(log: str, topic: str) -> str:
    """``<log>__<topic with / as _>``: one sequence file per source log and topic."""
    clean = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{log}__{topic.strip('/')}").strip("_.-")
    return clean or "annotations"


def _labelset(refs: dict[str, ScanRef], wanted: str | None) -> LabelSet:
    """The label set: ``wanted``, else the one the export indexes name (they must agree)."""
    named = {r.labelset for r in refs.values() if r.labelset}
    if wanted is None and len(named) > 1:
        raise InputError(f"the exports name several label sets ({', '.join(sorted(named))}); pass --labelset")
    name = wanted or (named.pop() if named else None)
    if name is None:
        raise InputError(f"the {REVIEW_FILE} files name no label set; pass --labelset")
    try:
        return get_labelset(name)
    except UnknownNameError as exc:
        raise InputError(str(exc)) from None


class _Loader:
    """Reads and checks returned scans (category maps cached per export folder)."""

    def __init__(self, labelset: LabelSet) -> None:
        self.labelset = labelset
        self._classes: dict[Path, dict[int, int]] = {}
        self.intensity_max = next(
            (p.intensity_max for p in PRESETS.values() if p.labelset == labelset.name), 255.0
        )

    def classes(self, ret: Returned) -> dict[int, int]:
        """Segments.ai category id -> class id: the release's list, else the one we exported."""
        assert ret.segments is not None
        if ret.segments.categories is not None:
            return category_classes(ret.segments.categories, self.labelset.class_names, str(ret.labels_file))
        folder = ret.ref.folder
        if folder not in self._classes:
            path = folder / CATEGORIES_FILE
            if not path.is_file():
                raise InputError(f"{ret.labels_file}: no {CATEGORIES_FILE} in {folder} to map its categories")
            cats = load_json(path)
            listed = cats.get("categories") if isinstance(cats, dict) else None
            if not isinstance(listed, list):
                raise InputError(f"{path}: no categories list")
            self._classes[folder] = category_classes(listed, self.labelset.class_names, str(path))
        return self._classes[folder]

    def load(self, ret: Returned, notes: list[str]) -> AnnotatedScan:
        """The scan of ``ret``: points checked against the export, labels as class ids."""
        cloud = read_pcd_cloud(ret.points_file)
        problem = order_problem(ret.ref.entry, cloud.xyz)
        if problem:
            raise InputError(f"{ret.points_file}: {problem}")
        if ret.segments is not None:
            labels = label_class_ids(ret.segments, self.classes(ret), str(ret.labels_file))
        elif cloud.label_values is None:
            raise InputError(f"{ret.points_file}: no label field")
        else:
            labels = class_ids(cloud.label_values, self.labelset.num_classes, str(ret.points_file))
        if len(labels) != len(cloud.xyz):
            raise InputError(
                f"{ret.labels_file}: {len(labels)} point annotations for the {len(cloud.xyz)} points "
                "of the scan"
            )
        if ret.ref.entry.get("predicted_sha256") == labels_digest(labels):
            notes.append(f"{ret.labels_file}: labels unchanged from the export (the network's own)")
        points = np.empty((len(labels), 4), dtype=np.float32)
        points[:, :3] = cloud.xyz
        points[:, 3] = self._intensity(cloud.intensity, ret.ref.entry.get("intensity_scale"), len(labels))
        source = {"file": ret.labels_file.name, "format": ret.fmt, "mtime_ns": ret.mtime_ns}
        return AnnotatedScan(ret.ref, points, labels, source)

    def _intensity(self, raw: np.ndarray | None, scale: float | None, n: int) -> np.ndarray:
        """Raw PCD intensity in the training scale: the label job's factor, else its automatic rule."""
        if raw is None:
            return np.zeros(n, np.float32)
        if scale is None:
            finite = raw[np.isfinite(raw)]
            scale = self.intensity_max if finite.size and finite.max() <= 1.0 else self.intensity_max / 255.0
        return (raw * np.float32(scale)).astype(np.float32)


def _check_all(
    rets: list[Returned], loader: _Loader, summary: AnnotationsSummary, errors: list[str]
) -> list[Returned]:
    """The returns that load and pass every check (the others' errors go to ``errors``)."""
    good: list[Returned] = []
    for ret in rets:
        try:
            loader.load(ret, summary.notes)
        except InputError as exc:
            errors.append(str(exc))
            continue
        good.append(ret)
    return good


def convert_annotations(
    root: str | Path,
    output: str | Path,
    *,
    labelset: str | None = None,
    split: str = "train",
    skip_bad: bool = False,
) -> AnnotationsSummary:
    """Convert every annotated scan under ``root`` into the dataset ``output`` (added to it if it
    exists); InputError listing every bad file unless ``skip_bad``."""
    root, out = Path(root), Path(output)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder of annotated scans")
    refs = read_identities(root)
    if not refs:
        raise InputError(f"{root}: no {REVIEW_FILE} (written by `harpnext export scans`) under it")
    ls = _labelset(refs, labelset)
    summary = AnnotationsSummary(out)
    errors: list[str] = []
    rets = choose_returns(root, refs, summary.notes, errors)
    loader = _Loader(ls)
    good = _check_all(rets, loader, summary, errors)
    if errors and not skip_bad:
        raise InputError("\n".join(errors), hint="fix or remove these files (or pass --skip-bad)")
    summary.skipped = errors
    if not good:
        raise InputError(f"{root}: no annotated scans to convert")
    DatasetWriter(out, labelset=ls.name, dataset=DATASET_NAME)  # checks the output before any work
    by_sequence: dict[str, list[Returned]] = {}
    for ret in good:
        by_sequence.setdefault(sequence_name(ret.ref.log, ret.ref.topic), []).append(ret)
    for seq, items in sorted(by_sequence.items()):
        _merge_sequence(out, ls, split, seq, items, loader, summary)
    summary.manifest = DatasetWriter(out, labelset=ls.name, dataset=DATASET_NAME).finish()
    return summary


# ----------------------------------------------------------------------------- one sequence file
@dataclass
class _OldRow:
    """A row already in the sequence file: where it is and which file it came from."""

    group: int
    row: int
    source: dict[str, Any]


def _old_rows(path: Path) -> dict[int, _OldRow]:
    """The rows of an existing sequence file by log time, with their recorded source files."""
    if not path.is_file():
        return {}
    pf = pq.ParquetFile(path)
    recorded = {
        int(r["log_time_ns"]): r
        for r in json.loads((pf.metadata.metadata or {}).get(META_ANNOTATIONS.encode(), b"[]"))
    }
    rows: dict[int, _OldRow] = {}
    for g in range(pf.num_row_groups):
        times = pf.read_row_group(g, columns=["log_time_ns"]).column(0).to_pylist()
        for r, t in enumerate(times):
            key = int(t) if t is not None else -1 - len(rows)
            rows[key] = _OldRow(g, r, recorded.get(key, {"file": "?", "mtime_ns": 0}))
    return rows


def _decide(ret: Returned, old: _OldRow | None, summary: AnnotationsSummary) -> bool:
    """Whether the returned scan goes in (new, or newer than the dataset's copy); notes the choice."""
    if old is None:
        summary.added += 1
        return True
    same = old.source.get("file") == ret.labels_file.name and old.source.get("mtime_ns") == ret.mtime_ns
    if same:
        summary.unchanged += 1
        return False
    if ret.mtime_ns > int(old.source.get("mtime_ns", 0)):
        summary.replaced += 1
        summary.notes.append(
            f"{ret.ref.name}: annotated again: {ret.labels_file} is newer than the dataset's "
            f"{old.source.get('file')}, kept it"
        )
        return True
    summary.unchanged += 1
    summary.notes.append(
        f"{ret.ref.name}: {ret.labels_file} is older than the dataset's {old.source.get('file')}; kept that"
    )
    return False


def _merge_sequence(
    out: Path,
    ls: LabelSet,
    split: str,
    seq: str,
    items: list[Returned],
    loader: _Loader,
    summary: AnnotationsSummary,
) -> None:
    """Write ``seq`` with its old rows and the new or newer scans, in log-time order."""
    writer = DatasetWriter(out, labelset=ls.name, dataset=items[0].ref.log)
    path = writer.path(split, seq)
    old = _old_rows(path)
    incoming = {
        ret.ref.log_time_ns: ret for ret in items if _decide(ret, old.get(ret.ref.log_time_ns), summary)
    }
    if not incoming:
        return
    summary.sequences.append(seq)
    old_file = pq.ParquetFile(path) if old else None
    with writer.sequence(split, seq) as w:
        sources = []
        for index, t in enumerate(sorted(set(old) | set(incoming))):
            if t in incoming:
                scan = loader.load(incoming[t], [])
                _add_new(w, index, scan)
                sources.append({"log_time_ns": t, "name": scan.ref.name, **scan.source})
            else:
                assert old_file is not None
                _copy_old(w, index, old_file, old[t])
                sources.append({"log_time_ns": t, **old[t].source})
        w.metadata[META_ANNOTATIONS] = json.dumps(sources)


def _add_new(w: SequenceWriter, index: int, scan: AnnotatedScan) -> None:
    """Append one annotated scan with its identity."""
    e = scan.ref.entry
    pose = e.get("pose")
    w.add(
        frame_index=index,
        timestamp_ns=int(e.get("stamp_ns") or scan.ref.log_time_ns),
        frame_id=str(e.get("frame_id") or ""),
        points=scan.points,
        labels=scan.labels,
        pose=None if pose is None else np.asarray(pose, np.float64).reshape(4, 4),
        topic=scan.ref.topic,
        log_time_ns=scan.ref.log_time_ns,
    )


def _copy_old(w: SequenceWriter, index: int, pf: pq.ParquetFile, old: _OldRow) -> None:
    """Append a row of the previous sequence file unchanged (but its frame index)."""
    row = pf.read_row_group(old.group).slice(old.row, 1).to_pylist()[0]
    points = np.stack([np.asarray(row[c], np.float32) for c in ("x", "y", "z", "intensity")], axis=1)
    w.add(
        frame_index=index,
        timestamp_ns=row["timestamp_ns"],
        frame_id=row["frame_id"],
        points=points,
        labels=None if row["label"] is None else np.asarray(row["label"], np.uint8),
        ring=None if row["ring"] is None else np.asarray(row["ring"], np.uint16),
        time=None if row["time"] is None else np.asarray(row["time"], np.float32),
        pose=None if row["pose"] is None else np.asarray(row["pose"], np.float64).reshape(4, 4),
        topic=row["topic"],
        log_time_ns=row["log_time_ns"],
    )
