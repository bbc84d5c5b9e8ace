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
from pipeline.pointcloud import Codec, codec_for, is_pointcloud_schema
from pipeline.sources import MessageRecord, open_source

GROUND_TRUTH_SUFFIX = "/ground_truth"
_MAX_PENDING = 64

Pair = tuple[np.ndarray, np.ndarray]
#: a message's side ("scan" for the scored cloud or its stored labels, "truth") and its base topic
SideOf = Callable[[str], tuple[str, str] | None]
#: (value, header stamp) of a message on a side, or None to pass the message over
Decode = Callable[[MessageRecord, str], tuple[np.ndarray, int] | None]


@dataclass
class LogPairing:
    """What was found while pairing (filled as the stream is consumed)."""

    topics: dict[str, int] = field(default_factory=dict)  # base topic -> scans paired
    unpaired_scans: int = 0
    unpaired_truth: int = 0
    notes: list[str] = field(default_factory=list)


@dataclass
class _Held:
    """Values waiting for their mate, per side and base topic, by header stamp; the bases seen per side."""

    pairing: LogPairing
    waiting: dict[str, dict[str, OrderedDict[int, np.ndarray]]] = field(
        default_factory=lambda: {"scan": {}, "truth": {}}
    )
    found: dict[str, set[str]] = field(default_factory=lambda: {"scan": set(), "truth": set()})

    def match(self, side: str, base: str, stamp: int, value: np.ndarray) -> Pair | None:
        """(scan, truth) when the other side holds ``stamp``; else ``value`` waits (None)."""
        other = self.waiting["truth" if side == "scan" else "scan"].setdefault(base, OrderedDict())
        if stamp in other:
            mate = other.pop(stamp)
            return (value, mate) if side == "scan" else (mate, value)
        self._hold(self.waiting[side].setdefault(base, OrderedDict()), stamp, value, side)
        return None

    def _hold(self, buffer: OrderedDict[int, np.ndarray], stamp: int, value: np.ndarray, side: str) -> None:
        """Keep ``value`` at ``stamp``; the oldest beyond ``_MAX_PENDING`` are dropped as unpaired."""
        buffer[stamp] = value
        while len(buffer) > _MAX_PENDING:
            buffer.popitem(last=False)
            if side == "scan":
                self.pairing.unpaired_scans += 1
            else:
                self.pairing.unpaired_truth += 1

    def left(self, side: str, bases: set[str] | None = None) -> int:
        """How many values still wait on ``side`` (on ``bases`` only, if given)."""
        held = self.waiting[side]
        return sum(len(v) for base, v in held.items() if bases is None or base in bases)


def _stream_pairs(
    path: str | Path,
    side_of: SideOf,
    decode: Decode,
    held: _Held,
    progress: Callable[[float | None], None] | None,
) -> Iterator[Pair]:
    """One pass over the log: each message on a side is decoded and paired by stamp with its mate.

    ``progress`` hears the fraction read after every message that was decoded.
    """
    source = open_source(path)
    try:
        for rec in source.records():
            if not isinstance(rec, MessageRecord):
                continue
            side = side_of(rec.channel.topic)
            if side is None:
                continue
            kind, base = side
            got = decode(rec, kind)
            if got is None:
                continue
            value, stamp = got
            held.found[kind].add(base)
            pair = held.match(kind, base, stamp, value)
            if pair is not None:
                yield _pair(*pair, base, stamp, held.pairing)
            if progress is not None:
                progress(source.progress())
    finally:
        source.close()


def _truth_base(name: str) -> str | None:
    """``T`` for a ``T/ground_truth`` topic, else None."""
    return name[: -len(GROUND_TRUTH_SUFFIX)] if name.endswith(GROUND_TRUTH_SUFFIX) else None


def log_pairs(
    path: str | Path,
    intensity_max: float,
    topic: str | None = None,
    pairing: LogPairing | None = None,
    progress: Callable[[float | None], None] | None = None,
) -> Iterator[Pair]:
    """Yield (points (N,4) float32 in the preset's intensity scale, truth (N,) uint8) per paired scan."""
    pairing = pairing if pairing is not None else LogPairing()
    plan = TopicPlan((topic,) if topic else (), intensity_max, None, "/labelled", pairing.notes.append)
    truth_codecs: dict[int, Codec] = {}

    def side_of(name: str) -> tuple[str, str] | None:
        base = _truth_base(name)
        side = ("scan", name) if base is None else ("truth", base)
        return side if topic is None or side[1] == topic else None

    def decode(rec: MessageRecord, side: str) -> tuple[np.ndarray, int] | None:
        if side == "truth":
            return _decode_truth(rec, truth_codecs)
        item = plan.prepare(rec)
        if item.points is None or item.cloud is None:
            return None
        return item.points, item.cloud.stamp_ns

    held = _Held(pairing)
    yield from _stream_pairs(path, side_of, decode, held, progress)
    gt_topics = held.found["truth"]
    if topic is not None and topic not in gt_topics:
        raise InputError(f"{path}: no {topic}{GROUND_TRUTH_SUFFIX} topic to score {topic} against")
    if not gt_topics:
        raise InputError(
            f"{path}: no '<topic>{GROUND_TRUTH_SUFFIX}' topic; nothing to score against "
            "(simulated drives from `harpnext synth` carry one)"
        )
    pairing.unpaired_scans += held.left("scan", gt_topics)
    pairing.unpaired_truth += held.left("truth")


def _pair(points: np.ndarray, labels: np.ndarray, topic: str, stamp: int, pairing: LogPairing) -> Pair:
    """The pair of one scan, counted for its topic; InputError when the two differ in length."""
    if len(points) != len(labels):
        raise InputError(f"{topic} at stamp {stamp}: {len(points)} points but {len(labels)} truth labels")
    pairing.topics[topic] = pairing.topics.get(topic, 0) + 1
    return points, labels


def _decode_truth(rec: MessageRecord, codecs: dict[int, Codec]) -> tuple[np.ndarray, int]:
    """(``label`` field as uint8, header stamp) of a cloud message; InputError for anything else."""
    ch = rec.channel
    codec = codecs.get(ch.id)
    if codec is None:
        if ch.schema is None or not is_pointcloud_schema(ch.schema_name):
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
) -> Iterator[Pair]:
    """Yield (predicted labels, truth) per scan of a log labelled by ``harpnext label``: the ``label``
    field of ``T<suffix>`` against ``T/ground_truth``, paired by header stamp; no network runs."""
    pairing = pairing if pairing is not None else LogPairing()
    codecs: dict[int, Codec] = {}

    def side_of(name: str) -> tuple[str, str] | None:
        base = _truth_base(name)
        if base is not None:
            side = ("truth", base)
        elif name.endswith(suffix):
            side = ("scan", name[: -len(suffix)])
        else:
            return None
        return side if topic is None or side[1] == topic else None

    held = _Held(pairing)
    yield from _stream_pairs(path, side_of, lambda rec, _side: _decode_truth(rec, codecs), held, progress)
    if not held.found["scan"] & held.found["truth"]:
        what = f"{topic}{suffix}" if topic else f"'<topic>{suffix}'"
        raise InputError(
            f"{path}: no {what} topic with a matching '{GROUND_TRUTH_SUFFIX}' topic; label the log "
            "with `harpnext label` first, or evaluate the original log to label it on the fly"
        )
    pairing.unpaired_scans += held.left("scan")
    pairing.unpaired_truth += held.left("truth")
