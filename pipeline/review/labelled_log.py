"""Read labelled scans back: from an MCAP written by ``harpnext label`` or from its Parquet output.

One :class:`LabelledFrame` per labelled cloud, in log order per topic, with the ground truth attached
where the log has ``<topic>/ground_truth`` (paired by header stamp, as ``pipeline.evaluate.log``
does). :func:`open_labelled` also returns the run's facts (the ``harpnext`` metadata record, or the
Parquet footer's ``harpnext.*`` keys) and the label set's names and colours. Used by ``render``,
``report`` and ``export``; the log is streamed, never held whole.
"""

from __future__ import annotations

import contextlib
import json
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import DTypeLike

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from pipeline.errors import LogError
from pipeline.pointcloud import Cloud, Codec, codec_for, find_intensity, is_pointcloud_schema

if TYPE_CHECKING:
    from mcap.reader import McapReader
    from mcap.records import Channel, Message, Schema

GROUND_TRUTH_SUFFIX = "/ground_truth"
LABELLED_SUFFIX = "/labelled"
_MAX_PENDING = 16  # labelled frames held while their truth is on its way


@dataclass
class LabelledFrame:
    """One labelled scan: points, predicted labels and scores, and the truth where the log has it."""

    topic: str  # the input topic (``/lidar/points``), not the labelled one
    index: int  # index of the scan within its topic
    log_time_ns: int
    stamp_ns: int
    xyz: np.ndarray  # (N, 3) float32
    intensity: np.ndarray | None  # (N,) float32 as stored
    labels: np.ndarray  # (N,) uint8, 255 = ignore
    scores: np.ndarray  # (N,) float32
    entropy: np.ndarray | None = None
    truth: np.ndarray | None = None  # (N,) uint8 where the log has ground truth
    frame_id: str = ""  # the sensor frame of the cloud's header


@dataclass
class LabelledLog:
    """What a labelled output says about itself."""

    path: Path
    kind: str  # "mcap" or "parquet"
    facts: dict[str, str]  # the harpnext metadata record (keys without the "harpnext." prefix)
    class_names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    topics: dict[str, str] = field(default_factory=dict)  # input topic -> labelled topic

    @property
    def name(self) -> str:
        return self.path.stem


def _labelset_info(facts: dict[str, str]) -> tuple[tuple[str, ...], tuple[tuple[int, int, int], ...]]:
    try:
        names = tuple(json.loads(facts["class_names"]))
        colors = tuple(tuple(int(v) for v in c) for c in json.loads(facts["class_colors"]))
        if len(colors) == len(names) and names:
            return names, colors  # type: ignore[return-value]
    except (KeyError, ValueError, TypeError):
        pass
    ls = get_labelset(facts.get("labelset") or "nuscenes16")
    return ls.class_names, ls.colors


def open_labelled(path: str | Path) -> LabelledLog:
    """The facts of a labelled MCAP or Parquet file; raises InputError for anything else."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (expected a labelled .mcap or .parquet)")
    if path.suffix.lower() == ".parquet":
        facts = _parquet_facts(path)
        names, colors = _labelset_info(facts)
        return LabelledLog(path, "parquet", facts, names, colors)
    facts = _mcap_facts(path)
    names, colors = _labelset_info(facts)
    topics: dict[str, str] = {}
    with contextlib.suppress(ValueError):
        topics = {str(k): str(v) for k, v in json.loads(facts.get("topics", "{}")).items()}
    return LabelledLog(path, "mcap", facts, names, colors, topics)


def _parquet_facts(path: Path) -> dict[str, str]:
    """The footer's ``harpnext.*`` keys (prefix dropped), with the label set's colours when absent."""
    import pyarrow.parquet as pq

    try:
        meta = pq.ParquetFile(path).schema_arrow.metadata or {}
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
        raise InputError(f"{path}: not a readable Parquet file ({exc})") from None
    facts = {
        k.decode()[len("harpnext.") :]: v.decode()
        for k, v in meta.items()
        if k.decode().startswith("harpnext.")
    }
    if "labelset" in facts and "class_colors" not in facts:
        facts["class_colors"] = json.dumps([list(c) for c in get_labelset(facts["labelset"]).colors])
    return facts


def _mcap_facts(path: Path) -> dict[str, str]:
    """The ``harpnext`` metadata record of an MCAP (the last one, if several); {} when there is none."""
    facts: dict[str, str] = {}
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            reader = make_reader(f)
            for rec in reader.iter_metadata():
                if rec.name == "harpnext":
                    facts = dict(rec.metadata)
    except Exception as exc:  # noqa: BLE001 - mcap raises several types for a damaged file
        raise InputError(f"{path}: cannot read its MCAP summary ({exc})") from None
    return facts


def iter_frames(log: LabelledLog, topic: str | None = None, truth: bool = True) -> Iterator[LabelledFrame]:
    """Every labelled scan of ``log`` (of ``topic`` only, if given), with truth where there is one."""
    if log.kind == "parquet":
        yield from _parquet_frames(log, topic)
    else:
        yield from _mcap_frames(log, topic, truth)


def _parquet_frames(log: LabelledLog, topic: str | None) -> Iterator[LabelledFrame]:
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(log.path)
    names = set(pf.schema_arrow.names)
    cols = [
        c
        for c in ("topic", "sequence", "frame_index", "timestamp_ns", "log_time_ns", "frame_id")
        if c in names
    ]
    cols += [c for c in ("x", "y", "z", "intensity", "label", "score", "entropy") if c in names]
    if not {"x", "y", "z", "label"} <= names:
        raise InputError(f"{log.path}: not a scan-schema Parquet file (needs x, y, z, label)")
    counters: dict[str, int] = {}
    for g in range(pf.num_row_groups):
        table = pf.read_row_group(g, columns=cols)
        for r in range(table.num_rows):
            row = {c: table.column(c)[r] for c in cols}
            t = row.get("topic")
            name = t.as_py() if t is not None and t.is_valid else row["sequence"].as_py()
            if (topic is not None and name != topic) or not row["label"].is_valid:
                continue
            idx = counters.get(name, 0)
            counters[name] = idx + 1
            yield _parquet_frame(row, name, idx, log.path)


def _row_values(row: dict[str, Any], c: str, dtype: DTypeLike) -> np.ndarray | None:
    """Column ``c`` of one Parquet row (a list of per-point values) as an array; None when null or absent."""
    v = row.get(c)
    return None if v is None or not v.is_valid else np.asarray(v.values, dtype=dtype)


def _point_values(row: dict[str, Any], c: str, dtype: DTypeLike, where: str) -> np.ndarray:
    """Column ``c`` of one Parquet row, which a scan needs: InputError when it is null."""
    values = _row_values(row, c, dtype)
    if values is None:
        raise InputError(f"{where}: a labelled scan with a null {c} column")
    return values


def _parquet_frame(row: dict[str, Any], name: str, idx: int, path: Path) -> LabelledFrame:
    """The frame of one scan-schema row (pyarrow scalars by column name) whose ``label`` is set."""
    where = f"{path} ({name} scan {idx})"
    xyz = np.stack([_point_values(row, c, np.float32, where) for c in "xyz"], axis=1)
    labels = _point_values(row, "label", np.uint8, where)
    scores = _row_values(row, "score", np.float32)
    log_time = row.get("log_time_ns")
    return LabelledFrame(
        topic=name,
        index=idx,
        log_time_ns=int(log_time.as_py()) if log_time is not None and log_time.is_valid else 0,
        stamp_ns=int(row["timestamp_ns"].as_py()),
        xyz=xyz,
        intensity=_row_values(row, "intensity", np.float32),
        labels=labels,
        scores=scores if scores is not None else np.ones(len(labels), np.float32),
        entropy=_row_values(row, "entropy", np.float32),
        frame_id=str(row["frame_id"].as_py() or "") if row.get("frame_id") is not None else "",
    )


@dataclass
class _TruthMatch:
    """Labelled frames waiting for their truth, and truths that came first, per input topic by stamp.

    ``truth`` False: frames go out at once. ``gt_known`` (the topics with a ground-truth channel, from
    the file's summary; None for an unindexed file) lets frames of other topics go out at once too.
    """

    truth: bool
    gt_known: set[str] | None
    pending: dict[str, OrderedDict[int, LabelledFrame]] = field(default_factory=dict)
    early: dict[str, OrderedDict[int, np.ndarray]] = field(default_factory=dict)

    def add_truth(self, base: str, stamp: int, labels: np.ndarray) -> Iterator[LabelledFrame]:
        """The frame this truth completes (truth set where the lengths agree), or hold the truth."""
        waiting = self.pending.get(base)
        if waiting and stamp in waiting:
            frame = waiting.pop(stamp)
            if len(labels) == len(frame.labels):
                frame.truth = labels
            yield frame
            return
        buf = self.early.setdefault(base, OrderedDict())
        buf[stamp] = labels
        while len(buf) > _MAX_PENDING:
            buf.popitem(last=False)

    def add_frame(self, base: str, frame: LabelledFrame) -> Iterator[LabelledFrame]:
        """``frame`` with the truth that came first, or at once when none will come; else it waits."""
        early = self.early.get(base)
        got = early.pop(frame.stamp_ns, None) if early is not None else None
        if got is not None and len(got) == len(frame.labels):
            frame.truth = got
            yield frame
        elif not self.truth or (self.gt_known is not None and base not in self.gt_known):
            yield frame
        else:
            waiting = self.pending.setdefault(base, OrderedDict())
            waiting[frame.stamp_ns] = frame
            yield from _drain(waiting, keep_last=_MAX_PENDING)

    def rest(self) -> Iterator[LabelledFrame]:
        """The frames still waiting at the end of the log, without truth."""
        for waiting in self.pending.values():
            yield from _drain(waiting, keep_last=0)


def _truth_topics(reader: McapReader) -> set[str] | None:
    """The input topics with a ``/ground_truth`` channel, from the summary; None when there is none."""
    try:
        summary = reader.get_summary()
    except Exception:  # noqa: BLE001 - an unindexed file: pair lazily
        summary = None
    if summary is None:
        return None
    return {
        c.topic[: -len(GROUND_TRUTH_SUFFIX)]
        for c in summary.channels.values()
        if c.topic.endswith(GROUND_TRUTH_SUFFIX)
    }


def _side(name: str, labelled_to_base: dict[str, str]) -> tuple[str, str] | None:
    """("truth" | "pred", input topic) of a channel, or None for a channel that is neither."""
    if name.endswith(GROUND_TRUTH_SUFFIX):
        return "truth", name[: -len(GROUND_TRUTH_SUFFIX)]
    if name in labelled_to_base:
        return "pred", labelled_to_base[name]
    if not labelled_to_base and name.endswith(LABELLED_SUFFIX):
        return "pred", name[: -len(LABELLED_SUFFIX)]
    return None


def _mcap_frames(log: LabelledLog, topic: str | None, truth: bool) -> Iterator[LabelledFrame]:
    from mcap.reader import make_reader

    labelled_to_base = {v: k for k, v in log.topics.items()}
    codecs: dict[int, Codec | None] = {}
    counters: dict[str, int] = {}
    with open(log.path, "rb") as f:
        reader = make_reader(f)
        match = _TruthMatch(truth, _truth_topics(reader))
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                side = _side(channel.topic, labelled_to_base)
                if side is None:
                    continue
                kind, base = side
                if (topic is not None and base != topic) or (kind == "truth" and not truth):
                    continue
                cloud = _decode(schema, channel, message, codecs)
                if cloud is None:
                    continue
                if kind == "truth":
                    if "label" in cloud.field_names:
                        yield from match.add_truth(
                            base, cloud.stamp_ns, cloud.column("label").astype(np.uint8)
                        )
                    continue
                frame = _frame(cloud, base, counters, message.log_time)
                if frame is not None:
                    yield from match.add_frame(base, frame)
        except LogError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged MCAP: say where, in one line
            raise InputError(
                f"{log.path}: cannot read its messages ({exc.__class__.__name__}: {exc})"
            ) from None
    yield from match.rest()


def _drain(waiting: OrderedDict[int, LabelledFrame], keep_last: int) -> Iterator[LabelledFrame]:
    """Release the oldest frames waiting for their truth, all but the newest ``keep_last``."""
    while len(waiting) > keep_last:
        yield waiting.popitem(last=False)[1]


def _decode(
    schema: Schema | None, channel: Channel, message: Message, codecs: dict[int, Codec | None]
) -> Cloud | None:
    """The cloud of a message, through its channel's codec (kept in ``codecs``); None if not a cloud."""
    if channel.id not in codecs:
        codecs[channel.id] = (
            codec_for(schema.name, schema.encoding, schema.data, channel.message_encoding)
            if schema is not None and is_pointcloud_schema(schema.name)
            else None
        )
    codec = codecs[channel.id]
    if codec is None:
        return None
    try:
        return codec.decode(message.data)
    except LogError as exc:
        raise LogError(
            f"cannot decode the message on {channel.topic} at log time {message.log_time}: {exc}"
        ) from exc


def _frame(cloud: Cloud, base: str, counters: dict[str, int], log_time: int) -> LabelledFrame | None:
    names = cloud.field_names
    label_name = "label_pred" if "label_pred" in names else "label"
    score_name = "score_pred" if "score_pred" in names else "score"
    if label_name not in names:
        return None
    xyz = np.stack([cloud.column(c).astype(np.float32) for c in ("x", "y", "z")], axis=1)
    inten = find_intensity(names)
    idx = counters.get(base, 0)
    counters[base] = idx + 1
    labels = cloud.column(label_name).astype(np.uint8)
    return LabelledFrame(
        topic=base,
        index=idx,
        log_time_ns=int(log_time),
        stamp_ns=cloud.stamp_ns,
        xyz=xyz,
        intensity=cloud.column(inten).astype(np.float32) if inten else None,
        labels=labels,
        scores=(
            cloud.column(score_name).astype(np.float32)
            if score_name in names
            else np.ones(len(labels), np.float32)
        ),
        entropy=cloud.column("entropy").astype(np.float32) if "entropy" in names else None,
        frame_id=cloud.frame_id,
    )
