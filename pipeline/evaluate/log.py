"""Scans and their ground truth from a log: a LiDAR topic ``T`` paired with ``T/ground_truth``.

The simulator (``harpnext synth``) writes ``/lidar/points`` and ``/lidar/points/ground_truth``: the
same points, in the same order, with a ``label`` (uint8 class id, 255 = ignore) field. Clouds are
paired by header stamp (a truth cloud may come before or after its scan); the log is read once, as a
stream, and only a few unpaired clouds are held at a time.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harpnext.errors import InputError
from pipeline.errors import LogError
from pipeline.label import TopicPlan
from pipeline.pointcloud import codec_for, is_pointcloud_schema
from pipeline.sources import MessageRecord, open_source

GROUND_TRUTH_SUFFIX = "/ground_truth"
_MAX_PENDING = 64


@dataclass
class LogPairing:
    """What was found while pairing (filled as the stream is consumed)."""

    topics: dict[str, int] = field(default_factory=dict)  # base topic -> scans paired
    unpaired_scans: int = 0
    unpaired_truth: int = 0
    notes: list[str] = field(default_factory=list)


def log_pairs(
    path: str | Path,
    intensity_max: float,
    topic: str | None = None,
    pairing: LogPairing | None = None,
    progress: Callable[[float | None], None] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield (points (N,4) float32 in the preset's intensity scale, truth (N,) uint8) per paired scan."""
    pairing = pairing if pairing is not None else LogPairing()
    plan = TopicPlan((topic,) if topic else (), intensity_max, None, "/labelled", pairing.notes.append)
    truth_codecs: dict[int, object] = {}
    scans: dict[str, OrderedDict] = {}
    truths: dict[str, OrderedDict] = {}
    gt_topics: set[str] = set()
    source = open_source(path)
    try:
        for rec in source.records():
            if not isinstance(rec, MessageRecord):
                continue
            name = rec.channel.topic
            if name.endswith(GROUND_TRUTH_SUFFIX):
                base = name[: -len(GROUND_TRUTH_SUFFIX)]
                if topic is not None and base != topic:
                    continue
                labels, stamp = _decode_truth(rec, truth_codecs)
                gt_topics.add(base)
                pending = scans.setdefault(base, OrderedDict())
                if stamp in pending:
                    yield _pair(pending.pop(stamp), labels, base, stamp, pairing)
                else:
                    _hold(truths.setdefault(base, OrderedDict()), stamp, labels, pairing, "truth")
            else:
                if topic is not None and name != topic:
                    continue
                item = plan.prepare(rec)
                if item.points is None:
                    continue
                stamp = item.cloud.stamp_ns
                pending = truths.setdefault(name, OrderedDict())
                if stamp in pending:
                    yield _pair(item.points, pending.pop(stamp), name, stamp, pairing)
                else:
                    _hold(scans.setdefault(name, OrderedDict()), stamp, item.points, pairing, "scan")
            if progress is not None:
                progress(source.progress())
    finally:
        source.close()
    if topic is not None and topic not in gt_topics:
        raise InputError(f"{path}: no {topic}{GROUND_TRUTH_SUFFIX} topic to score {topic} against")
    if not gt_topics:
        raise InputError(
            f"{path}: no '<topic>{GROUND_TRUTH_SUFFIX}' topic; nothing to score against "
            "(simulated drives from `harpnext synth` carry one)"
        )
    pairing.unpaired_scans += sum(len(scans.get(t, ())) for t in gt_topics)
    pairing.unpaired_truth += sum(len(v) for v in truths.values() if v)


def _hold(buffer: OrderedDict, stamp: int, value, pairing: LogPairing, kind: str) -> None:
    buffer[stamp] = value
    while len(buffer) > _MAX_PENDING:
        buffer.popitem(last=False)
        if kind == "scan":
            pairing.unpaired_scans += 1
        else:
            pairing.unpaired_truth += 1


def _pair(points: np.ndarray, labels: np.ndarray, topic: str, stamp: int, pairing: LogPairing):
    if len(points) != len(labels):
        raise InputError(f"{topic} at stamp {stamp}: {len(points)} points but {len(labels)} truth labels")
    pairing.topics[topic] = pairing.topics.get(topic, 0) + 1
    return points, labels


def _decode_truth(rec: MessageRecord, codecs: dict) -> tuple[np.ndarray, int]:
    ch = rec.channel
    codec = codecs.get(ch.id)
    if codec is None:
        if not is_pointcloud_schema(ch.schema_name):
            raise InputError(
                f"{ch.topic}: ground truth must be a point cloud with a 'label' field, "
                f"not {ch.schema_name or 'schemaless'} messages"
            )
        codec = codec_for(ch.schema_name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
        if codec is None:
            raise InputError(f"{ch.topic}: unsupported encoding {ch.message_encoding} for ground truth")
        codecs[ch.id] = codec
    try:
        cloud = codec.decode(rec.data)
    except LogError as exc:
        raise LogError(
            f"cannot decode the ground truth on {ch.topic} at log time {rec.log_time}: {exc}"
        ) from exc
    if "label" not in cloud.field_names:
        raise InputError(f"{ch.topic}: ground-truth clouds have no 'label' field")
    labels = cloud.column("label")
    if labels.dtype.kind not in "ui":
        raise InputError(f"{ch.topic}: 'label' field is {labels.dtype}, expected an integer class id")
    if labels.size and (int(labels.min()) < 0 or int(labels.max()) > 255):
        raise InputError(f"{ch.topic}: 'label' values outside 0..255")
    return labels.astype(np.uint8, copy=False), cloud.stamp_ns


def log_label_pairs(
    path: str | Path,
    suffix: str = "/labelled",
    topic: str | None = None,
    pairing: LogPairing | None = None,
    progress: Callable[[float | None], None] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield (predicted labels, truth) per scan of a log labelled by ``harpnext label``: the ``label``
    field of ``T<suffix>`` against ``T/ground_truth``, paired by header stamp; no network runs."""
    pairing = pairing if pairing is not None else LogPairing()
    codecs: dict[int, object] = {}
    sides: dict[str, dict[str, OrderedDict]] = {"pred": {}, "truth": {}}
    found = {"pred": set(), "truth": set()}
    source = open_source(path)
    try:
        for rec in source.records():
            if not isinstance(rec, MessageRecord):
                continue
            name = rec.channel.topic
            if name.endswith(GROUND_TRUTH_SUFFIX):
                kind, base = "truth", name[: -len(GROUND_TRUTH_SUFFIX)]
            elif name.endswith(suffix):
                kind, base = "pred", name[: -len(suffix)]
            else:
                continue
            if topic is not None and base != topic:
                continue
            labels, stamp = _decode_truth(rec, codecs)
            found[kind].add(base)
            other = sides["truth" if kind == "pred" else "pred"].setdefault(base, OrderedDict())
            if stamp in other:
                mate = other.pop(stamp)
                pred, truth = (labels, mate) if kind == "pred" else (mate, labels)
                yield _pair(pred, truth, base, stamp, pairing)
            else:
                _hold(
                    sides[kind].setdefault(base, OrderedDict()),
                    stamp,
                    labels,
                    pairing,
                    "scan" if kind == "pred" else "truth",
                )
            if progress is not None:
                progress(source.progress())
    finally:
        source.close()
    both = found["pred"] & found["truth"]
    if not both:
        what = f"{topic}{suffix}" if topic else f"'<topic>{suffix}'"
        raise InputError(
            f"{path}: no {what} topic with a matching '{GROUND_TRUTH_SUFFIX}' topic; label the log "
            "with `harpnext label` first, or evaluate the original log to label it on the fly"
        )
    pairing.unpaired_scans += sum(len(v) for v in sides["pred"].values())
    pairing.unpaired_truth += sum(len(v) for v in sides["truth"].values())
