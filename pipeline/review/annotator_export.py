"""Hand labelled scans to annotators: PCD files and Segments.ai point-cloud segmentation labels.

PCD: v0.7, ``DATA binary``, fields x y z intensity (F4), label (U4, as PCL's ``PointXYZRGBL``),
rgb (F4 holding 0x00RRGGBB, PCL's packing) and score (F4), unorganised (HEIGHT 1); PCL's
``pcl::io::loadPCDFile`` and CloudCompare read it.

Segments.ai: for every scan its PCD (the sample to upload) and ``<name>.segments.json``, the label
``attributes`` of a "3D point cloud / segmentation" label as Segments.ai documents it
(docs.segments.ai, Reference > Label types > 3D point cloud > Segmentation labels, format_version
0.1): ``annotations`` (one object per predicted class, ``{"id", "category_id"}``) and
``point_annotations`` (one object id per point, in point order, 0 = unlabelled); plus one
``segments_categories.json`` per folder with the dataset's category list in their "categories and
task attributes" format (``{"format_version": "0.1", "categories": [{"name", "id", "color"}]}``).
Category ids are class id + 1 (Segments.ai reserves 0 for unlabelled); ignored points (255) get 0.

Files are named after their log, topic and log time: ``drive__lidar_points__1717243200102000000``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harpnext.atomic import atomic_target, write_text_atomic
from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError
from pipeline.output_guard import check_overwrite
from pipeline.pointcloud.colors import color_table, label_colors, pack_rgb
from pipeline.review.labelled_log import LabelledFrame, LabelledLog, iter_frames, open_labelled
from pipeline.review.ranking import DEFAULT_RANKING, DEFAULT_SPREAD, RANKINGS, ScanSummary, rank, summarise
from pipeline.review.scan_identity import identity_fields, intensity_scale_of

FORMATS = ("pcd", "segments")
PCD_FIELDS = ("x", "y", "z", "intensity", "label", "rgb", "score")
_PCD_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("intensity", "<f4"),
        ("label", "<u4"),
        ("rgb", "<f4"),
        ("score", "<f4"),
    ]
)


def pcd_header(n: int) -> bytes:
    """The v0.7 header of an unorganised binary cloud of ``n`` points with :data:`PCD_FIELDS`."""
    return (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(PCD_FIELDS)}\n"
        "SIZE 4 4 4 4 4 4 4\n"
        "TYPE F F F F U F F\n"
        "COUNT 1 1 1 1 1 1 1\n"
        f"WIDTH {n}\n"
        "HEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\n"
        "DATA binary\n"
    ).encode("ascii")


def pcd_bytes(frame: LabelledFrame, table: np.ndarray) -> bytes:
    """The whole PCD file of one frame."""
    n = len(frame.labels)
    pts = np.zeros(n, dtype=_PCD_DTYPE)
    pts["x"], pts["y"], pts["z"] = frame.xyz[:, 0], frame.xyz[:, 1], frame.xyz[:, 2]
    if frame.intensity is not None:
        pts["intensity"] = frame.intensity
    pts["label"] = frame.labels
    pts["rgb"] = pack_rgb(label_colors(frame.labels, table))
    pts["score"] = frame.scores
    return pcd_header(n) + pts.tobytes()


def segments_label(labels: np.ndarray) -> dict:
    """Segments.ai point-cloud segmentation label attributes: one object per class present."""
    labels = np.asarray(labels, dtype=np.uint8)
    object_ids = labels.astype(np.int64) + 1
    object_ids[labels == IGNORE_INDEX] = 0
    present = np.unique(object_ids[object_ids > 0])
    return {
        "format_version": "0.1",
        "annotations": [{"id": int(i), "category_id": int(i)} for i in present],
        "point_annotations": object_ids.tolist(),
    }


def segments_categories(class_names: Sequence[str], colors: Sequence[Sequence[int]]) -> dict:
    """The Segments.ai category list of a label set (id = class id + 1)."""
    return {
        "format_version": "0.1",
        "categories": [
            {"name": name, "id": i + 1, "color": [int(v) for v in colors[i]]}
            for i, name in enumerate(class_names)
        ],
    }


def scan_name(log: LabelledLog, frame: LabelledFrame) -> str:
    """``<log>__<topic with / as _>__<log time ns>``: unique per scan, safe as a file name."""
    topic = re.sub(r"[^A-Za-z0-9_.-]+", "_", frame.topic).strip("_") or "topic"
    return f"{log.name}__{topic}__{frame.log_time_ns}"


@dataclass(frozen=True)
class ExportedScan:
    """One exported scan: where it came from, how sure the network was, the files written."""

    name: str
    topic: str
    log_time_ns: int
    mean_score: float
    low_score_share: float
    files: tuple[Path, ...]
    identity: dict = field(default_factory=dict)  # review.json's trace of the scan (scan_identity)
    mean_entropy: float | None = None  # with a log labelled with --uncertainty


def _review(
    log: LabelledLog, topic: str | None, k: int | None, threshold: float, ranking: str, spread: bool
) -> Iterator[tuple[LabelledFrame, ScanSummary]]:
    """(frame, summary): every frame in log order, or (``k`` given) the ``k`` to review first in
    ``ranking``'s order (``spread``: one a stretch of the log); the log is read twice then
    (summaries first), never held whole."""
    classes = len(log.class_names)

    def summary(seq: int, f: LabelledFrame) -> ScanSummary:
        return summarise(seq, f.log_time_ns, f.labels, f.scores, f.entropy, classes, threshold)

    frames = iter_frames(log, topic, truth=False)
    if k is None:
        for seq, f in enumerate(frames):
            yield f, summary(seq, f)
        return
    chosen = rank([summary(seq, f) for seq, f in enumerate(frames)], k, ranking, spread=spread)
    place = {s.seq: i for i, s in enumerate(chosen)}
    picked = [(place[seq], f) for seq, f in enumerate(iter_frames(log, topic, truth=False)) if seq in place]
    for i, f in sorted(picked, key=lambda t: t[0]):
        yield f, chosen[i]


def export_scans(
    log_path: str | Path,
    out_dir: str | Path,
    *,
    fmt: str = "pcd",
    review: int | None = None,
    topic: str | None = None,
    overwrite: bool = False,
    threshold: float = 0.5,
    ranking: str = DEFAULT_RANKING,
    spread: bool = DEFAULT_SPREAD,
) -> list[ExportedScan]:
    """Write the scans of a labelled log, or the ``review`` to correct first in ``ranking``'s order
    (:mod:`pipeline.review.ranking`: score, entropy or balanced; ``spread``: at most one from each
    of ``review`` stretches of the log)."""
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r}; choose {' or '.join(FORMATS)}")
    if ranking not in RANKINGS:
        raise InputError(f"unknown ranking {ranking!r}; choose {', '.join(RANKINGS)}")
    if review is not None and review < 1:
        raise InputError("--review must be at least 1")
    log = open_labelled(log_path)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: the output is a folder")
    table = color_table(log.colors)
    done = [
        _write_scan(log, frame, summary, out, fmt, table, overwrite)
        for frame, summary in _review(log, topic, review, threshold, ranking, spread)
    ]
    if not done:
        raise InputError(f"{log_path}: no labelled scans{f' on {topic}' if topic else ''} to export")
    if fmt == "segments":
        write_text_atomic(
            out / "segments_categories.json",
            json.dumps(segments_categories(log.class_names, log.colors), indent=2) + "\n",
        )
    picked = (ranking, spread) if review else None
    _write_review_index(out, log_path, done, log.facts.get("labelset"), picked)
    return done


def _write_scan(
    log: LabelledLog,
    frame: LabelledFrame,
    summary: ScanSummary,
    out: Path,
    fmt: str,
    table: np.ndarray,
    overwrite: bool,
) -> ExportedScan:
    """The PCD of one frame (and its Segments.ai label for ``segments``); refuses to overwrite unasked."""
    name = scan_name(log, frame)
    files = [out / f"{name}.pcd"]
    if fmt == "segments":
        files.append(out / f"{name}.segments.json")
    for p in files:
        check_overwrite(p, overwrite)
    with atomic_target(files[0]) as tmp:
        tmp.write_bytes(pcd_bytes(frame, table))
    if fmt == "segments":
        write_text_atomic(files[1], json.dumps(segments_label(frame.labels), separators=(",", ":")))
    identity = identity_fields(
        frame.xyz,
        frame.labels,
        stamp_ns=frame.stamp_ns,
        frame_id=frame.frame_id,
        intensity_scale=_intensity_scale(log, frame.topic),
    )
    s = summary
    return ExportedScan(
        name,
        frame.topic,
        frame.log_time_ns,
        s.mean_score,
        s.low_score_share,
        tuple(files),
        identity,
        s.mean_entropy,
    )


def _intensity_scale(log: LabelledLog, topic: str) -> float | None:
    """The factor the label job applied to the topic's raw intensity (its ``intensity`` rules)."""
    try:
        rules = json.loads(log.facts.get("intensity") or "{}")
    except ValueError:
        return None
    return intensity_scale_of(rules.get(topic)) if isinstance(rules, dict) else None


def _write_review_index(
    out: Path,
    log_path: str | Path,
    done: list[ExportedScan],
    labelset: str | None = None,
    picked: tuple[str, bool] | None = None,
) -> None:
    """``review.json``: the exported scans in order, with their scores, files and identity, and the
    ranking that picked them and whether spread over the log (absent when every scan was exported)."""
    index = [
        {
            "name": s.name,
            "topic": s.topic,
            "log_time_ns": s.log_time_ns,
            "mean_score": round(s.mean_score, 5),
            "low_score_share": round(s.low_score_share, 5),
            **({} if s.mean_entropy is None else {"mean_entropy": round(s.mean_entropy, 5)}),
            "files": [p.name for p in s.files],
            **s.identity,
        }
        for s in done
    ]
    write_text_atomic(
        out / "review.json",
        json.dumps(
            {
                "source": str(log_path),
                "labelset": labelset,
                **({"ranking": picked[0], "spread": picked[1]} if picked else {}),
                "scans": index,
            },
            indent=2,
        ),
    )
