"""The labelling job: Source -> decode thread -> bounded queue -> batches -> Segmenter -> encode -> Sink.

A background thread reads the log once and decodes the LiDAR messages (numpy views over the
message bytes, then one (N,4) float32 array per scan). The main thread batches ``batch_size``
scans and sends them to the device in one call. A write thread encodes and writes every record,
each labelled cloud right after its source message, in log order, while the next batch runs.
Memory is bounded by the queue depths and the batch size, never by the log length.

Intensity scaling (``intensity_scale=None``, the default rule, per topic, decided on its first scan):
the field is looked up as intensity, i, reflectivity, remission; a uint8/int8 field is taken as
0..255; any other field is taken as 0..1 if every finite value of the first scan is within 0..1,
else as 0..255; values are then scaled to the preset's training range (nuScenes 0..255,
SemanticKITTI 0..1). An explicit ``intensity_scale`` multiplies raw values instead. A cloud
without an intensity field gets 0 and one warning per topic.
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harpnext.errors import InputError, WeightsError
from pipeline.errors import CorruptLogError, LogError
from pipeline.pointcloud import (
    Codec,
    codec_for,
    find_intensity,
    is_pointcloud_schema,
    xyz_intensity,
)
from pipeline.sinks import (
    LabelledScan,
    McapSink,
    ParquetSink,
    check_output,
    labelled_suffix,
    output_format,
)
from pipeline.sources import MessageRecord, Record, open_source

_END = object()


@dataclass
class LabelOptions:
    """Everything ``harpnext label`` accepts (see ``pipeline/commands/label.py``)."""

    input: Path
    output: Path
    weights: Path | None = None
    preset: str | None = None
    device: str = "auto"
    precision: str = "fp32"
    batch_size: int | None = None  # None: harpnext.inference.batch_size.auto_batch_size
    topics: tuple[str, ...] = ()
    labelled_suffix: str = "/labelled"
    compression: str = "zstd"
    intensity_scale: float | None = None
    salvage: bool = False
    overwrite: bool = False
    quiet: bool = False
    progress: bool | None = None  # None: when stderr is a terminal and not quiet
    queue_size: int = 0  # 0: 4 x batch_size records


@dataclass
class LabelSummary:
    """What a job did; ``timings`` splits the wall time (read+decode runs on its own thread)."""

    output: Path
    scans: int = 0
    points: int = 0
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    class_counts: np.ndarray = field(default_factory=lambda: np.zeros(256, dtype=np.int64))
    class_names: tuple[str, ...] = ()
    wall_s: float = 0.0
    timings: dict[str, float] = field(
        default_factory=lambda: {"read_decode": 0.0, "predict": 0.0, "encode_write": 0.0}
    )
    salvaged_at: str | None = None
    weights: str = ""
    weights_sha256: str | None = None

    @property
    def scans_per_s(self) -> float:
        return self.scans / self.wall_s if self.wall_s > 0 else 0.0

    def class_shares(self) -> dict[str, float]:
        total = max(int(self.class_counts.sum()), 1)
        out = {name: self.class_counts[i] / total for i, name in enumerate(self.class_names)}
        out["ignored"] = self.class_counts[255] / total
        return out

    def format(self) -> str:
        lines = [
            f"labelled {self.scans} scans ({self.points:,} points) on {len(self.topics)} topic(s) in "
            f"{self.wall_s:.2f} s ({self.scans_per_s:.2f} scans/s) -> {self.output}"
        ]
        for topic, n in self.topics.items():
            lines.append(f"  {topic}: {n} scans")
        shares = sorted(self.class_shares().items(), key=lambda kv: -kv[1])
        lines.append("  classes: " + ", ".join(f"{k} {v:.1%}" for k, v in shares if v > 0))
        if self.salvaged_at:
            lines.append(f"  salvaged: input broken at {self.salvaged_at}; everything before it was labelled")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------- topic plan
@dataclass
class _Topic:
    codec: Codec | None
    selected: bool
    decided: bool = False
    intensity: str | None = None
    scale: float = 1.0
    frames: int = 0


@dataclass
class _Item:
    record: Record
    topic: _Topic | None = None
    cloud: object = None
    points: np.ndarray | None = None
    frame_index: int = 0
    position: float | None = None  # fraction of the log read when this record was read


def _auto_source_max(cloud, name: str) -> float:
    col = cloud.column(name)
    if col.dtype.kind in "ui" and col.dtype.itemsize == 1:
        return 255.0
    finite = col[np.isfinite(col)] if col.dtype.kind == "f" else col
    if finite.size and float(finite.min()) >= 0.0 and float(finite.max()) <= 1.0:
        return 1.0
    return 255.0


class TopicPlan:
    """Decides per channel whether and how to label it; runs on the decode thread."""

    def __init__(
        self,
        topics: tuple[str, ...],
        intensity_max: float,
        intensity_scale: float | None,
        suffix: str,
        note: Callable[[str], None],
    ):
        self.named = set(topics)
        self.intensity_max = intensity_max
        self.intensity_scale = intensity_scale
        self.suffix = suffix
        self.note = note
        self.by_channel: dict[int, _Topic] = {}
        self.seen_topics: dict[str, str] = {}
        self.rules: dict[str, str] = {}

    def _topic(self, rec: MessageRecord) -> _Topic:
        t = self.by_channel.get(rec.channel.id)
        if t is None:
            ch = rec.channel
            self.seen_topics[ch.topic] = ch.schema_name
            codec = None
            if is_pointcloud_schema(ch.schema_name):
                codec = codec_for(ch.schema_name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
            if ch.topic in self.named and codec is None:
                raise LogError(
                    f"topic {ch.topic} carries {ch.schema_name or 'schemaless'} "
                    f"({ch.message_encoding}) messages, not a supported point cloud "
                    "(sensor_msgs/PointCloud2 in ros1/cdr, foxglove.PointCloud in protobuf/json)"
                )
            selected = codec is not None and (ch.topic in self.named if self.named else True)
            t = _Topic(codec, selected)
            self.by_channel[ch.id] = t
        return t

    def _decide(self, topic: str, t: _Topic, cloud) -> None:
        t.decided = True
        names = cloud.field_names
        if not self.named and ("label" in names or topic.endswith(self.suffix)):
            t.selected = False
            self.note(
                f"skipping {topic}: its clouds already carry a label field (name it with --topic to label it)"
            )
            return
        t.intensity = find_intensity(names)
        if t.intensity is None:
            t.scale = 0.0
            self.rules[topic] = "none (0)"
            self.note(
                f"warning: {topic} has no intensity field (looked for intensity, i, reflectivity, "
                "remission); labelling with intensity 0"
            )
        elif self.intensity_scale is not None:
            t.scale = float(self.intensity_scale)
            self.rules[topic] = f"{t.intensity} x {t.scale:g} (--intensity-scale)"
        else:
            src = _auto_source_max(cloud, t.intensity)
            t.scale = self.intensity_max / src
            self.rules[topic] = f"{t.intensity} 0..{src:g} x {t.scale:g} -> 0..{self.intensity_max:g}"

    def prepare(self, rec: Record) -> _Item:
        if not isinstance(rec, MessageRecord):
            return _Item(rec)
        t = self._topic(rec)
        if not t.selected:
            return _Item(rec)
        topic = rec.channel.topic
        try:
            cloud = t.codec.decode(rec.data)
        except LogError as exc:
            raise LogError(
                f"cannot decode the {rec.channel.schema_name} message on {topic} at log time "
                f"{rec.log_time}: {exc}"
            ) from exc
        if not t.decided:
            self._decide(topic, t, cloud)
            if not t.selected:
                return _Item(rec)
        points = xyz_intensity(cloud, t.intensity, t.scale)
        item = _Item(rec, t, cloud, points, t.frames)
        t.frames += 1
        return item


# ------------------------------------------------------------------------------------------ the job
def resolve_weights(weights: Path | None) -> tuple[Path, bool]:
    """The weights to use: ``weights``, else the bundled demo weights; (path, is_demo)."""
    if weights is not None:
        return Path(weights), False
    from harpnext.inference.weights_file import DEMO_WEIGHTS

    if Path(DEMO_WEIGHTS).is_file():
        return Path(DEMO_WEIGHTS), True
    raise WeightsError("no weights given and no bundled demo weights in this install; pass --weights PATH")


class _Progress:
    """A rich progress bar on stderr (fraction of the log read, scans, scans/s, ETA), or nothing."""

    def __init__(self, enabled: bool):
        self.bar = None
        self.stopped = False
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("labelling"),
            BarColumn(),
            TaskProgressColumn(),
            TextColumn("{task.fields[scans]} scans, {task.fields[rate]:.1f} scans/s"),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.task = self.bar.add_task("label", total=1.0, scans=0, rate=0.0)
        self.bar.start()

    def print(self, text: str) -> None:
        if self.bar is not None:
            self.bar.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=sys.stderr)

    def update(self, fraction: float | None, scans: int, elapsed: float) -> None:
        if self.bar is not None:
            extra = {} if fraction is None else {"completed": fraction}
            self.bar.update(self.task, scans=scans, rate=scans / elapsed if elapsed > 0 else 0.0, **extra)

    def close(self) -> None:
        if self.bar is not None and not self.stopped:
            self.stopped = True
            self.bar.stop()


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _decode_loop(source, plan: TopicPlan, q: queue.Queue, stop: threading.Event, timings: dict) -> None:
    spent = 0.0
    try:
        it = source.records()
        while not stop.is_set():
            t0 = time.perf_counter()
            rec = next(it, _END)
            if rec is _END:
                spent += time.perf_counter() - t0
                break
            item = plan.prepare(rec)
            item.position = source.progress()
            spent += time.perf_counter() - t0
            if not _put(q, item, stop):
                return
        timings["read_decode"] = spent
        _put(q, _END, stop)
    except BaseException as exc:  # noqa: BLE001 - handed to the main thread, which decides
        timings["read_decode"] = spent
        _put(q, exc, stop)


class _WriteThread(threading.Thread):
    """Encodes and writes batches in order on its own thread, so the device never waits on zstd.

    At most two batches wait for it; an error in the sink is re-raised in the main thread at the
    next ``submit`` or at ``finish``.
    """

    def __init__(self, sink, summary: LabelSummary, progress: _Progress, t_start: float):
        super().__init__(name="harpnext-write", daemon=True)
        self.sink, self.summary, self.progress, self.t_start = sink, summary, progress, t_start
        self.q: queue.Queue = queue.Queue(maxsize=2)
        self.error: BaseException | None = None

    def run(self) -> None:
        while True:
            job = self.q.get()
            if job is None:
                return
            if self.error is None:
                try:
                    self._write(job)
                except BaseException as exc:  # noqa: BLE001 - handed to the main thread
                    self.error = exc

    def _write(self, job: list) -> None:
        s, t0 = self.summary, time.perf_counter()
        for it, pred in job:
            self.sink.copy(it.record)
            if pred is not None:
                self.sink.add_scan(
                    LabelledScan(
                        it.record,
                        it.cloud,
                        it.topic.codec,
                        it.points,
                        pred.labels,
                        pred.scores,
                        it.frame_index,
                    )
                )
                topic = it.record.channel.topic
                s.topics[topic] = s.topics.get(topic, 0) + 1
                s.scans += 1
                s.points += int(pred.labels.shape[0])
                s.class_counts += np.bincount(pred.labels, minlength=256)
        s.timings["encode_write"] += time.perf_counter() - t0
        if any(pred is not None for _, pred in job):  # progress: what is written, not what is read
            self.progress.update(job[-1][0].position, s.scans, time.perf_counter() - self.t_start)

    def submit(self, job: list) -> None:
        if self.error is not None:
            raise self.error
        self.q.put(job)

    def finish(self) -> None:
        """Wait until everything submitted is written; re-raise the sink's error, if any."""
        self.q.put(None)
        self.join()
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Stop after what is queued (used on the error path); never raises."""
        if self.is_alive():
            self.error = self.error or RuntimeError("aborted")
            self.q.put(None)
            self.join(timeout=30.0)


def _harpnext_metadata(
    seg,
    weights: Path,
    opts: LabelOptions,
    source,
    topics: dict[str, str],
    rules: dict[str, str],
    salvaged: str | None,
) -> dict[str, str]:
    from harpnext import __version__
    from harpnext.data.labelsets import get_labelset

    ls = get_labelset(seg.preset.labelset)
    return {
        "version": __version__,
        "preset": seg.preset.name,
        "labelset": ls.name,
        "weights": weights.name,
        "weights_sha256": seg.weights_sha256 or "",
        "class_names": json.dumps(list(seg.class_names)),
        "class_colors": json.dumps([list(c) for c in ls.colors]),
        "ignore_index": str(ls.ignore_index),
        "label_field": "label (uint8)",
        "score_field": "score (float32)",
        "topics": json.dumps(topics),
        "intensity": json.dumps(rules),
        "source": Path(opts.input).name,
        "source_container": source.container,
        "source_profile": source.profile,
        "source_library": source.library,
        "salvaged_at": salvaged or "",
    }


def run_label(opts: LabelOptions, segmenter=None) -> LabelSummary:
    """Label every LiDAR scan of ``opts.input`` into ``opts.output``; raises typed errors on bad input."""
    t_start = time.perf_counter()
    if opts.batch_size is not None and opts.batch_size < 1:
        raise InputError("--batch-size must be at least 1")
    fmt = output_format(opts.output)
    inp, out = Path(opts.input), Path(opts.output)
    if out.exists() and inp.exists() and os.path.samefile(inp, out):
        raise InputError(f"{out}: the output would overwrite the input")
    if inp.resolve() in out.resolve().parents:
        raise InputError(f"{out}: the output would be written inside the input bag folder")
    check_output(out, opts.overwrite)
    source = open_source(inp, salvage=opts.salvage)
    progress = _Progress(
        bool(opts.progress) if opts.progress is not None else (not opts.quiet and sys.stderr.isatty())
    )
    say = progress.print if not opts.quiet else (lambda text: None)
    try:
        if segmenter is None:
            from harpnext import Segmenter

            weights, demo = resolve_weights(opts.weights)
            segmenter = Segmenter.from_weights(
                weights, device=opts.device, precision=opts.precision, preset=opts.preset
            )
            say(
                f"weights: {weights}{' (bundled demo)' if demo else ''}, preset {segmenter.preset.name}, "
                f"sha256 {(segmenter.weights_sha256 or '')[:12]}, device {segmenter.device}"
            )
        else:
            weights = Path(opts.weights or "in-memory")
        if opts.batch_size is None:
            from dataclasses import replace

            from harpnext.inference.batch_size import auto_batch_size

            opts = replace(
                opts, batch_size=auto_batch_size(segmenter.device, segmenter.preset, segmenter.precision)
            )
        return _run(opts, fmt, source, segmenter, weights, progress, say, t_start)
    finally:
        progress.close()
        source.close()


def _run(opts, fmt, source, seg, weights, progress, say, t_start) -> LabelSummary:
    from harpnext import __version__

    seg_preset = seg.preset
    summary = LabelSummary(
        output=Path(opts.output),
        class_names=tuple(seg.class_names),
        weights=str(weights),
        weights_sha256=seg.weights_sha256,
    )
    notes: queue.Queue[str] = queue.Queue()
    plan = TopicPlan(
        tuple(opts.topics),
        seg_preset.intensity_max,
        opts.intensity_scale,
        opts.labelled_suffix,
        notes.put,
    )
    if fmt == "mcap":
        sink = McapSink(
            opts.output,
            profile=source.profile,
            library=f"harpnext {__version__}",
            compression=opts.compression,
            overwrite=opts.overwrite,
            topic_name=labelled_suffix(opts.labelled_suffix),
        )
    else:
        meta = {
            "harpnext.preset": seg_preset.name,
            "harpnext.weights_sha256": seg.weights_sha256 or "",
            "harpnext.version": __version__,
            "harpnext.source": Path(opts.input).name,
        }
        sink = ParquetSink(
            opts.output,
            dataset=Path(opts.input).stem,
            labelset=seg_preset.labelset,
            class_names=seg.class_names,
            extra_metadata=meta,
            overwrite=opts.overwrite,
            compression=opts.compression,
        )
    q: queue.Queue = queue.Queue(maxsize=opts.queue_size or 4 * opts.batch_size + 4)
    stop = threading.Event()
    thread = threading.Thread(
        target=_decode_loop,
        args=(source, plan, q, stop, summary.timings),
        name="harpnext-decode",
        daemon=True,
    )
    thread.start()
    writer = _WriteThread(sink, summary, progress, t_start)
    writer.start()
    pending: list[_Item] = []
    n_pending = 0

    def flush() -> None:
        nonlocal n_pending
        scans = [it for it in pending if it.points is not None]
        t0 = time.perf_counter()
        preds = seg.predict([it.points for it in scans]) if scans else []
        summary.timings["predict"] += time.perf_counter() - t0
        by_id = {id(it): p for it, p in zip(scans, preds, strict=False)}
        writer.submit([(it, by_id.get(id(it))) for it in pending])
        pending.clear()
        n_pending = 0

    try:
        while True:
            item = q.get()
            while not notes.empty():
                say(notes.get())
            if item is _END:
                break
            if isinstance(item, BaseException):
                if opts.salvage and isinstance(item, CorruptLogError):
                    summary.salvaged_at = item.where or "unknown position"
                    say(
                        f"warning: {item.message}; --salvage: labelled every complete "
                        "message before the damage"
                    )
                    break
                raise item
            if item.points is None and n_pending == 0:
                writer.submit([(item, None)])  # nothing waits on the network: write it through
                continue
            pending.append(item)
            if item.points is not None:
                n_pending += 1
                if n_pending >= opts.batch_size:
                    flush()
        flush()
        writer.finish()
        progress.update(1.0, summary.scans, time.perf_counter() - t_start)
        while not notes.empty():
            say(notes.get())
        missing = sorted(plan.named - set(plan.seen_topics))
        if missing:
            raise LogError(
                f"topic(s) not in {opts.input}: {', '.join(missing)} "
                f"(topics: {', '.join(sorted(plan.seen_topics)) or 'none'})"
            )
        if summary.scans == 0:
            kinds = ", ".join(f"{t} ({s or 'schemaless'})" for t, s in sorted(plan.seen_topics.items()))
            raise LogError(
                f"{opts.input}: no point clouds to label (sensor_msgs/PointCloud2 or foxglove.PointCloud); "
                f"topics: {kinds or 'none'}"
            )
        t0 = time.perf_counter()
        topics = sink.labelled_topics or {t: t for t in summary.topics}
        sink.commit(
            _harpnext_metadata(seg, Path(weights), opts, source, topics, plan.rules, summary.salvaged_at)
        )
        summary.timings["encode_write"] += time.perf_counter() - t0
        summary.messages = sink.messages
    except BaseException:
        stop.set()
        writer.close()
        sink.abort()
        raise
    finally:
        stop.set()
        thread.join(timeout=5.0)
    summary.wall_s = time.perf_counter() - t_start
    if not opts.quiet:
        progress.close()
        say(summary.format())
    return summary
