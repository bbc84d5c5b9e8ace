"""Read labelled scans back: from an MCAP written by ``harpnext label`` or from its Parquet output.

One :class:`LabelledFrame` per labelled cloud, in log order per topic, with the ground truth attached
where the log has ``<topic>/ground_truth`` (paired by header stamp, as ``pipeline/evaluate_log.py``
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

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from pipeline.errors import LogError
from pipeline.pointcloud import codec_for, find_intensity, is_pointcloud_schema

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
        names, colors = _labelset_info(facts)
        return LabelledLog(path, "parquet", facts, names, colors)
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
    names, colors = _labelset_info(facts)
    topics: dict[str, str] = {}
    with contextlib.suppress(ValueError):
        topics = {str(k): str(v) for k, v in json.loads(facts.get("topics", "{}")).items()}
    return LabelledLog(path, "mcap", facts, names, colors, topics)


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
    cols = [c for c in ("topic", "sequence", "frame_index", "timestamp_ns", "log_time_ns") if c in names]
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
            if topic is not None and name != topic:
                continue
            label = row["label"]
            if not label.is_valid:
                continue

            def arr(c: str, dtype, row=row) -> np.ndarray | None:
                v = row.get(c)
                return None if v is None or not v.is_valid else np.asarray(v.values, dtype=dtype)

            xyz = np.stack([arr("x", np.float32), arr("y", np.float32), arr("z", np.float32)], axis=1)
            labels = arr("label", np.uint8)
            scores = arr("score", np.float32)
            log_time = row.get("log_time_ns")
            idx = counters.get(name, 0)
            counters[name] = idx + 1
            yield LabelledFrame(
                topic=name,
                index=idx,
                log_time_ns=int(log_time.as_py()) if log_time is not None and log_time.is_valid else 0,
                stamp_ns=int(row["timestamp_ns"].as_py()),
                xyz=xyz,
                intensity=arr("intensity", np.float32),
                labels=labels,
                scores=scores if scores is not None else np.ones(len(labels), np.float32),
                entropy=arr("entropy", np.float32),
            )


def _mcap_frames(log: LabelledLog, topic: str | None, truth: bool) -> Iterator[LabelledFrame]:
    from mcap.reader import make_reader

    labelled_to_base = {v: k for k, v in log.topics.items()}
    codecs: dict[int, object] = {}
    counters: dict[str, int] = {}
    pending: dict[str, OrderedDict] = {}  # base -> stamp -> frame waiting for its truth
    early: dict[str, OrderedDict] = {}  # base -> stamp -> truth that came first
    with open(log.path, "rb") as f:
        reader = make_reader(f)
        summary = None
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - an unindexed file: pair lazily
            summary = None
        gt_known: set[str] | None = None
        if summary is not None:
            gt_known = {
                c.topic[: -len(GROUND_TRUTH_SUFFIX)]
                for c in summary.channels.values()
                if c.topic.endswith(GROUND_TRUTH_SUFFIX)
            }
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                name = channel.topic
                if name.endswith(GROUND_TRUTH_SUFFIX):
                    kind, base = "truth", name[: -len(GROUND_TRUTH_SUFFIX)]
                elif name in labelled_to_base:
                    kind, base = "pred", labelled_to_base[name]
                elif not labelled_to_base and name.endswith(LABELLED_SUFFIX):
                    kind, base = "pred", name[: -len(LABELLED_SUFFIX)]
                else:
                    continue
                if (topic is not None and base != topic) or (kind == "truth" and not truth):
                    continue
                cloud = _decode(schema, channel, message, codecs)
                if cloud is None:
                    continue
                if kind == "truth":
                    if "label" not in cloud.field_names:
                        continue
                    lab = cloud.column("label").astype(np.uint8)
                    waiting = pending.get(base)
                    if waiting and cloud.stamp_ns in waiting:
                        frame = waiting.pop(cloud.stamp_ns)
                        if len(lab) == len(frame.labels):
                            frame.truth = lab
                        yield frame
                    else:
                        buf = early.setdefault(base, OrderedDict())
                        buf[cloud.stamp_ns] = lab
                        while len(buf) > _MAX_PENDING:
                            buf.popitem(last=False)
                    continue
                frame = _frame(cloud, base, counters, message.log_time)
                if frame is None:
                    continue
                got = early.get(base, {}).pop(cloud.stamp_ns, None)
                if got is not None and len(got) == len(frame.labels):
                    frame.truth = got
                    yield frame
                elif not truth or (gt_known is not None and base not in gt_known):
                    yield frame
                else:
                    waiting = pending.setdefault(base, OrderedDict())
                    waiting[cloud.stamp_ns] = frame
                    yield from _drain(waiting, keep_last=_MAX_PENDING)
        except LogError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged MCAP: say where, in one line
            raise InputError(
                f"{log.path}: cannot read its messages ({exc.__class__.__name__}: {exc})"
            ) from None
    for waiting in pending.values():
        yield from _drain(waiting, keep_last=0)


def _drain(waiting: OrderedDict, keep_last: int) -> Iterator[LabelledFrame]:
    """Release the oldest frames waiting for their truth, all but the newest ``keep_last``."""
    while len(waiting) > keep_last:
        yield waiting.popitem(last=False)[1]


def _decode(schema, channel, message, codecs: dict):
    codec = codecs.get(channel.id, False)
    if codec is False:
        codec = None
        if schema is not None and is_pointcloud_schema(schema.name):
            codec = codec_for(schema.name, schema.encoding, schema.data, channel.message_encoding)
        codecs[channel.id] = codec
    if codec is None:
        return None
    try:
        return codec.decode(message.data)
    except LogError as exc:
        raise LogError(
            f"cannot decode the message on {channel.topic} at log time {message.log_time}: {exc}"
        ) from exc


def _frame(cloud, base: str, counters: dict[str, int], log_time: int) -> LabelledFrame | None:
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
    )
