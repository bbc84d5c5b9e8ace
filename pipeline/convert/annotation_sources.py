"""What came back from annotators: which files hold which exported scan, and which of them counts.

Every exported scan is named in a ``review.json`` beside its files (``harpnext export scans``); the
returned files are found under the folder by name (``<scan>.pcd``, ``<scan>.segments.json``, or a
Segments.ai release file naming the scan as a sample). A returned file whose scan no ``review.json``
lists is not one of our exports. For each scan the labels come from its newest Segments.ai label
when there is one (the PCD beside it then gives the points), else from its newest PCD; a scan
returned more than once keeps the newer file and the choice is noted.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harpnext.errors import InputError
from pipeline.convert.segments_ai import (
    CATEGORIES_FILE,
    SegmentsLabel,
    is_label,
    is_release,
    load_json,
    read_labels,
)

REVIEW_FILE = "review.json"


@dataclass(frozen=True)
class ScanRef:
    """An exported scan's identity, from its ``review.json`` entry."""

    name: str
    log: str  # the source log's name (file stem)
    topic: str
    log_time_ns: int
    entry: dict[str, Any]  # the whole entry: stamp, frame, pose, point check, intensity scale
    labelset: str | None
    folder: Path  # the folder of its review.json (segments_categories.json is looked up there)


@dataclass(frozen=True)
class Returned:
    """One annotated scan: where its points and its labels are, and how new the labels are."""

    ref: ScanRef
    points_file: Path
    labels_file: Path
    fmt: str  # "pcd" (the label field) or "segments" (a Segments.ai label)
    mtime_ns: int
    segments: SegmentsLabel | None = None


def _files(root: Path, pattern: str) -> Iterator[Path]:
    """Files under ``root`` matching ``pattern``, sorted, outside hidden folders."""
    for p in sorted(root.rglob(pattern)):
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts):
            yield p


def read_identities(root: Path) -> dict[str, ScanRef]:
    """Every scan named by a ``review.json`` under ``root``, by scan name (a newer index wins)."""
    refs: dict[str, tuple[int, ScanRef]] = {}
    for path in _files(root, REVIEW_FILE):
        data = load_json(path)
        if not isinstance(data, dict) or not isinstance(data.get("scans"), list):
            raise InputError(f"{path}: not an export index (no scans list)")
        log = Path(str(data.get("source", ""))).stem
        mtime = path.stat().st_mtime_ns
        for entry in data["scans"]:
            try:
                ref = ScanRef(
                    str(entry["name"]),
                    log or str(entry["name"]).split("__")[0],
                    str(entry["topic"]),
                    int(entry["log_time_ns"]),
                    entry,
                    data.get("labelset"),
                    path.parent,
                )
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{path}: a scan entry without name, topic and log_time_ns") from None
            if ref.name not in refs or refs[ref.name][0] <= mtime:
                refs[ref.name] = (mtime, ref)
    return {name: ref for name, (_, ref) in refs.items()}


def find_segments_labels(root: Path, notes: list[str]) -> list[SegmentsLabel]:
    """Every Segments.ai label under ``root`` (label files and release files); other JSON is noted."""
    out: list[SegmentsLabel] = []
    for path in _files(root, "*.json"):
        if path.name in (REVIEW_FILE, CATEGORIES_FILE):
            continue
        data = load_json(path)
        if is_release(data) or is_label(data):
            out.extend(read_labels(path, data))
        else:
            notes.append(f"skipping {path}: not a Segments.ai label or release file")
    return out


def _newest(paths: list[Path], what: str, notes: list[str]) -> Path:
    """The most recently modified of ``paths``; a note when there were several."""
    best = max(paths, key=lambda p: (p.stat().st_mtime_ns, str(p)))
    if len(paths) > 1:
        others = ", ".join(str(p) for p in paths if p != best)
        notes.append(f"{what} annotated more than once: kept the newer {best} (not {others})")
    return best


def choose_returns(
    root: Path, refs: dict[str, ScanRef], notes: list[str], errors: list[str]
) -> list[Returned]:
    """One :class:`Returned` per annotated scan under ``root``; files of no export go to ``errors``."""
    pcds: dict[str, list[Path]] = {}
    for p in _files(root, "*.pcd"):
        pcds.setdefault(p.stem, []).append(p)
    labels: dict[str, list[SegmentsLabel]] = {}
    for label in find_segments_labels(root, notes):
        labels.setdefault(label.name, []).append(label)
    out: list[Returned] = []
    for name in sorted(set(pcds) | set(labels)):
        ref = refs.get(name)
        files = pcds.get(name, []) + [lab.path for lab in labels.get(name, [])]
        if ref is None:
            errors.append(
                f"{files[0]}: not one of our exports (no scan identity: no {REVIEW_FILE} lists {name})"
            )
            continue
        if name not in pcds:
            errors.append(f"{files[0]}: a Segments.ai label of {name} without its exported {name}.pcd")
            continue
        out.append(_returned(ref, pcds[name], labels.get(name, []), notes))
    return out


def _returned(ref: ScanRef, pcds: list[Path], labels: list[SegmentsLabel], notes: list[str]) -> Returned:
    """The scan's choice: the newest Segments.ai label (points from the newest PCD), else the newest PCD."""
    points = _newest(pcds, ref.name, notes if not labels else [])
    if not labels:
        return Returned(ref, points, points, "pcd", points.stat().st_mtime_ns)
    by_path = {lab.path: lab for lab in labels}
    newest = _newest(list(by_path), ref.name, notes)
    return Returned(ref, points, newest, "segments", newest.stat().st_mtime_ns, by_path[newest])
