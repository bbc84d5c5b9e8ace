"""Segments.ai point-cloud segmentation labels back: per point an object id, per object a category.

Read as the service hands them out (docs.segments.ai, Reference > Label types > 3D point cloud >
Segmentation labels, format_version 0.1): the label ``attributes`` alone (the
``<name>.segments.json`` we export, edited), a label object holding them (``{"attributes": ...}``),
or a release file (``{"dataset": {"task_attributes": {"categories"}, "samples": [{"name", "labels":
{"ground-truth": {"attributes"}}}]}}``), whose unlabelled samples are skipped. ``point_annotations``
is a list of ints or the SDK's compressed form (``{"encoding": "gzip-uint8-base64" |
"gzip-uint16-base64", "data"}``). Object id 0 is unlabelled; the rest map through ``annotations``
to category ids, and category ids through the category list (by name) to the label set's classes.
"""

from __future__ import annotations

import base64
import binascii
import gzip
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harpnext.data.labelsets import IGNORE_INDEX
from harpnext.errors import InputError

LABEL_SUFFIX = ".segments.json"
CATEGORIES_FILE = "segments_categories.json"
LABELSET_NAME = "ground-truth"
_ENCODINGS = {"gzip-uint8-base64": "<u1", "gzip-uint16-base64": "<u2"}


@dataclass(frozen=True)
class SegmentsLabel:
    """One scan's Segments.ai label: its sample name, object id per point, category per object."""

    name: str  # the sample name without .pcd: our scan name
    path: Path
    object_ids: np.ndarray  # (N,) int64, 0 = unlabelled
    objects: dict[int, int]  # object id -> category id
    categories: list[dict[str, Any]] | None  # the release's category list, when the file has one


def load_json(path: Path) -> Any:
    """A JSON file; InputError naming it when it is unreadable or truncated."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not readable JSON, or truncated ({exc})") from None


def is_release(data: Any) -> bool:
    """Whether a JSON document is a Segments.ai release file."""
    return isinstance(data, dict) and isinstance(data.get("dataset"), dict) and "samples" in data["dataset"]


def is_label(data: Any) -> bool:
    """Whether a JSON document is one label's attributes (or a label object holding them)."""
    return isinstance(data, dict) and "point_annotations" in data.get("attributes", data)


def point_ids(value: Any, where: str) -> np.ndarray:
    """``point_annotations`` (a list of ints, or the compressed form) as an int64 array."""
    if isinstance(value, dict):
        dtype = _ENCODINGS.get(str(value.get("encoding")))
        if dtype is None:
            raise InputError(f"{where}: unknown point_annotations encoding {value.get('encoding')!r}")
        try:
            raw = gzip.decompress(base64.b64decode(str(value.get("data", "")), validate=True))
        except (binascii.Error, OSError, EOFError, ValueError) as exc:
            raise InputError(f"{where}: point_annotations data is damaged or truncated ({exc})") from None
        return np.frombuffer(raw, dtype=dtype).astype(np.int64)
    if not isinstance(value, list):
        raise InputError(f"{where}: point_annotations is neither a list nor an encoded array")
    try:
        ids = np.asarray(value, dtype=np.int64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: point_annotations holds values that are not object ids") from None
    if ids.ndim != 1:
        raise InputError(f"{where}: point_annotations must be one id per point")
    return ids


def _label(name: str, path: Path, attrs: Any, categories: list[dict[str, Any]] | None) -> SegmentsLabel:
    where = f"{path} ({name})" if not path.name.startswith(name) else str(path)
    if not isinstance(attrs, dict) or "point_annotations" not in attrs:
        raise InputError(f"{where}: not a point-cloud segmentation label (no point_annotations)")
    try:
        objects = {int(a["id"]): int(a["category_id"]) for a in attrs.get("annotations") or []}
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: annotations must be objects with an id and a category_id") from None
    return SegmentsLabel(name, path, point_ids(attrs["point_annotations"], where), objects, categories)


def sample_name(name: str) -> str:
    """A Segments.ai sample name as our scan name (the uploaded file name without ``.pcd``)."""
    return name[: -len(".pcd")] if name.lower().endswith(".pcd") else name


def read_labels(path: Path, data: Any) -> list[SegmentsLabel]:
    """The labels of one JSON document: a single label (named after its file) or a release's samples."""
    if is_release(data):
        dataset = data["dataset"]
        cats = (dataset.get("task_attributes") or {}).get("categories")
        out = []
        for sample in dataset.get("samples") or []:
            label = (sample.get("labels") or {}).get(LABELSET_NAME)
            if not label or str(label.get("label_status", "")).upper() == "UNLABELED":
                continue
            out.append(_label(sample_name(str(sample.get("name", ""))), path, label.get("attributes"), cats))
        return out
    name = path.name
    name = name[: -len(LABEL_SUFFIX)] if name.endswith(LABEL_SUFFIX) else Path(name).stem
    return [_label(name, path, data.get("attributes", data), None)]


def category_classes(
    categories: list[dict[str, Any]], class_names: tuple[str, ...], where: str
) -> dict[int, int]:
    """Category id -> class id, matched by name; categories outside the label set are left out."""
    index = {n: i for i, n in enumerate(class_names)}
    try:
        return {int(c["id"]): index[c["name"]] for c in categories if c.get("name") in index}
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: categories must be objects with a name and an id") from None


def label_class_ids(label: SegmentsLabel, classes: dict[int, int], where: str) -> np.ndarray:
    """Per point the class id (uint8, 255 = unlabelled); InputError for an object id without an
    annotation or a category outside the class set."""
    ids = label.object_ids
    if ids.min(initial=0) < 0:
        raise InputError(f"{where}: negative object ids in point_annotations")
    known = np.array(sorted(label.objects), dtype=np.int64)
    stray = np.setdiff1d(np.unique(ids[ids != 0]), known)
    if len(stray):
        shown = ", ".join(str(int(i)) for i in stray[:8])
        raise InputError(f"{where}: point_annotations names objects without an annotation: {shown}")
    table = np.full(int(max(known.max(initial=0), ids.max(initial=0))) + 1, IGNORE_INDEX, dtype=np.uint8)
    outside = sorted({c for c in label.objects.values() if c not in classes})
    used = np.unique(ids)
    for obj, cat in label.objects.items():
        if cat in classes:
            table[obj] = classes[cat]
        elif obj in used:
            raise InputError(
                f"{where}: category ids outside the class set: {', '.join(map(str, outside[:8]))}"
            )
    table[0] = IGNORE_INDEX  # object 0 is Segments.ai's "unlabelled"
    return table[ids]
