"""The labelling job: Source -> decode -> batches -> Segmenter -> encode -> Sink.

The log is read once and its LiDAR messages decoded (numpy views over the message bytes, then
one (N,4) float32 array per scan); ``batch_size`` scans go to the device in one call; every
record is encoded and written, each labelled cloud right after its source message in log order.
From an MCAP into an MCAP, the input's chunks that are in the output's compression are copied
whole (``McapSource.records(chunks=True)``, ``McapSink``): only the labelled clouds are compressed,
in chunks of their own right after the input chunk their clouds were read from.
Off the CPU (CUDA), a decode thread fills a bounded queue and a write thread writes the last
batch while the next one runs, so the device never waits on the log. On the CPU, whose cores
the network's threads already use, the main thread reads, encodes, compresses and writes
between batches (see :func:`io_on_threads`). Memory is bounded by the queue depths and the batch size,
never by the log length.

Intensity scaling (``intensity_scale=None``, the default rule, per topic, decided on its first scan):
the field is looked up as intensity, i, reflectivity, remission; a uint8/int8 field is taken as
0..255; any other field is taken as 0..1 if every finite value of the first scan is within 0..1,
else as 0..255; values are then scaled to the preset's training range (nuScenes 0..255,
SemanticKITTI 0..1). An explicit ``intensity_scale`` multiplies raw values instead. A cloud
without an intensity field gets 0 and one warning per topic.
"""

from __future__ import annotations

import heapq
import json
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError, WeightsError
from pipeline.errors import CorruptLogError, LogError
from pipeline.packets import is_packet_schema
from pipeline.packets.assembler import ScanAssembler, read_metadata_file
from pipeline.pointcloud import (
    CloudDecodeError,
    Codec,
    codec_for,
    find_intensity,
    is_pointcloud_schema,
    xyz_intensity,
)
from pipeline.progress import ProgressBar
from pipeline.review.colors import color_table
from pipeline.review.uncertainty import ScanUncertainty, scan_uncertainty, uncertainty_json
from pipeline.sinks import (
    LabelledScan,
    McapSink,
    check_output,
    labelled_suffix,
    output_format,
)
from pipeline.sinks.atomic_folder import check_output_folder
from pipeline.sinks.base import FOLDER_FORMATS
from pipeline.sinks.folder_sinks import open_folder_sink, pose_lookup
from pipeline.sources import MessageRecord, Record, open_source
from pipeline.sources.containers import is_bag_folder
from pipeline.sources.mcap_source import McapSource
from pipeline.tf.messages import tf_poses_for

_END = object()


@dataclass
class LabelOptions:
    """Everything ``harpnext label`` accepts (see ``pipeline/commands/label.py``)."""

    input: Path
    output: Path
    weights: Path | None = None
    preset: str | None = None
    device: str = "auto"
    precision: str = "auto"  # fp16 on CUDA, bf16 on CPUs with bf16 units, else fp32
    batch_size: int | None = None  # None: harpnext.inference.batch_size.auto_batch_size
    topics: tuple[str, ...] = ()
    labelled_suffix: str = "/labelled"
    compression: str = "zstd"
    compression_level: int | None = None  # None: the compression's default (pipeline/sinks/mcap_writer.py)
    intensity_scale: float | None = None
    salvage: bool = False
    bad_messages: str = "fail"  # "skip": copy an undecodable scan through unlabelled, list it, go on
    overwrite: bool = False
    quiet: bool = False
    progress: bool | None = None  # None: when stderr is a terminal and not quiet
    queue_size: int = 0  # decode queue when the I/O runs on threads (CUDA); 0: 4 x batch_size records
    review_scans: int = 0  # keep the N scans with the lowest mean score in LabelSummary.review
    color: bool = True  # labelled clouds carry class colours (rgb / red, green, blue, alpha)
    uncertainty: bool = False  # labelled clouds / rows carry per-point entropy
    low_score_threshold: float = 0.5  # per-scan share of points below this score (pipeline/uncertainty.py)
    sensor_metadata: Path | None = None  # Ouster metadata JSON for packet logs and pcaps
    format: str | None = None  # output format; None: by suffix (see pipeline.sinks.base.FORMATS)
    fields: str | None = None  # column layout of headerless scan files ("x,y,z,intensity,...")
    compile: bool = False  # the network through torch.compile (harpnext.inference.compiled)
    overlap: bool | None = None  # decode and write on threads of their own; None: off the CPU (io_on_threads)


@dataclass
class LabelSummary:
    """What a job did; ``timings``: seconds reading and decoding, in ``Segmenter.predict``, and
    encoding and writing (on CUDA the first and last run on threads of their own, beside it)."""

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
    damage: list = field(default_factory=list)  # pipeline.sources.damage.Damage: regions --salvage skipped
    bad_messages: list = field(default_factory=list)  # (topic, log_time, reason) skipped unlabelled
    weights: str = ""
    weights_sha256: str | None = None
    # the lowest-scoring scans, (mean score, topic, log time ns), when LabelOptions.review_scans > 0
    review: list[tuple[float, str, int]] = field(default_factory=list)
    scan_uncertainty: list = field(default_factory=list)  # ScanUncertainty per scan, in log order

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
        if self.bad_messages:
            lines.append(
                f"  skipped {len(self.bad_messages)} undecodable message(s), copied through unlabelled:"
            )
            lines.extend(f"    {topic} at log time {t}: {why}" for topic, t, why in self.bad_messages[:20])
            if len(self.bad_messages) > 20:
                lines.append(f"    ... and {len(self.bad_messages) - 20} more (all in the harpnext metadata)")
        if self.damage:
            from pipeline.sources.damage import damage_total

            n_bytes, n_msgs = damage_total(self.damage)
            lost = "an unknown number of" if n_msgs is None else str(n_msgs)
            lines.append(
                f"  salvaged: skipped {len(self.damage)} damaged region(s), {n_bytes} bytes and {lost} "
                "messages lost; everything else was labelled"
            )
            lines.extend(f"    {d.describe()}" for d in self.damage)
        elif self.salvaged_at:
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
    copy: bool = True  # False for the clouds assembled from packets: labelled, not copied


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
        preset=None,
    ):
        self.preset = preset  # when given: warn once per topic if the sensor does not fit it
        self.named = set(topics)
        self.intensity_max = intensity_max
        self.intensity_scale = intensity_scale
        self.suffix = suffix
        self.note = note
        self.by_channel: dict[int, _Topic] = {}
        self.seen_topics: dict[str, str] = {}
        self.rules: dict[str, str] = {}
        self.skip_bad = False  # --bad-messages skip
        self.bad: list[tuple[str, int, str]] = []

    def _topic(self, rec: MessageRecord) -> _Topic:
        t = self.by_channel.get(rec.channel.id)
        if t is None:
            ch = rec.channel
            self.seen_topics[ch.topic] = ch.schema_name
            codec = None
            if is_pointcloud_schema(ch.schema_name):
                codec = codec_for(ch.schema_name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
            if ch.topic in self.named and codec is None and not is_packet_schema(ch.schema_name):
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
        if self.preset is not None:
            from pipeline.info.preset_advice import cloud_fit_warning

            warning = cloud_fit_warning(cloud, self.preset)
            if warning:
                self.note(f"warning: {topic}: {warning}")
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
            if t.decided and t.intensity is not None and t.intensity not in cloud.field_names:
                raise CloudDecodeError(f"no {t.intensity!r} field, unlike the topic's first scan")
        except LogError as exc:
            if self.skip_bad:
                self.bad.append((topic, rec.log_time, " ".join(str(exc).split())))
                return _Item(rec)  # copied through unlabelled
            raise LogError(
                f"cannot decode the {rec.channel.schema_name} message on {topic} at log time "
                f"{rec.log_time}: {exc}",
                hint="pass --bad-messages skip to copy such messages through unlabelled and go on",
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
    """The label job's bar (``pipeline.progress``): fraction of the log read, scans, scans/s, ETA."""

    def __init__(self, enabled: bool):
        self.bar = ProgressBar(
            "labelling",
            1.0,
            show=enabled,
            count=False,
            extra=("{task.fields[scans]} scans, {task.fields[rate]:.1f} scans/s", "ETA"),
            fields={"scans": 0, "rate": 0.0},
            transient=False,
        )

    def print(self, text: str) -> None:
        self.bar.print(text)

    def update(self, fraction: float | None, scans: int, elapsed: float) -> None:
        self.bar.update(fraction, scans=scans, rate=scans / elapsed if elapsed > 0 else 0.0)

    def close(self) -> None:
        self.bar.close()


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _decoded(
    source: Any,
    plan: TopicPlan,
    timings: dict,
    assembler: ScanAssembler,
    stop: threading.Event,
    chunks: bool = False,
) -> Iterator[_Item]:
    """The log's items in order: each record, then the clouds its packets completed (not copied).

    ``chunks``: an MCAP source also yields its chunks whole, for an MCAP sink to copy as they are.
    Adds the time spent reading and decoding to ``timings["read_decode"]`` (not the consumer's).
    """
    records = source.records(chunks=True) if chunks else source.records()
    while not stop.is_set():
        t0 = time.perf_counter()
        rec = next(records, _END)
        if rec is _END:
            timings["read_decode"] += time.perf_counter() - t0
            break
        item = plan.prepare(rec)
        item.position = source.progress()
        items = [item]
        for cloud in assembler.expand(rec):  # clouds from packets, labelled but not copied
            extra = plan.prepare(cloud)
            extra.copy, extra.position = False, item.position
            items.append(extra)
        timings["read_decode"] += time.perf_counter() - t0
        yield from items
    if not stop.is_set():
        t0 = time.perf_counter()
        items = []
        for cloud in assembler.finish():
            extra = plan.prepare(cloud)
            extra.copy = False
            items.append(extra)
        timings["read_decode"] += time.perf_counter() - t0
        yield from items


def _decode_loop(
    source,
    plan: TopicPlan,
    q: queue.Queue,
    stop: threading.Event,
    timings: dict,
    assembler: ScanAssembler,
    chunks: bool = False,
) -> None:
    """The decode thread: :func:`_decoded`'s items into ``q``, then ``_END`` or the error raised."""
    try:
        for item in _decoded(source, plan, timings, assembler, stop, chunks):
            if not _put(q, item, stop):
                return
        _put(q, _END, stop)
    except BaseException as exc:  # noqa: BLE001 - handed to the main thread, which decides
        _put(q, exc, stop)


class _Writer:
    """Encodes and writes batches in order: on its own thread (``threaded``) or in the caller's.

    Threaded, at most two batches wait for it, so the device never waits on zstd, and an error in
    the sink is re-raised in the main thread at the next ``submit`` or at ``finish``.
    """

    def __init__(
        self,
        sink,
        summary: LabelSummary,
        progress: _Progress,
        t_start: float,
        review_scans: int = 0,
        threshold: float = 0.5,
        *,
        threaded: bool = True,
    ):
        self.threshold = threshold
        self.sink, self.summary, self.progress, self.t_start = sink, summary, progress, t_start
        self.review_scans = review_scans
        self._review: list[tuple[float, int, str, int]] = []  # max-heap by -score, bounded
        self.q: queue.Queue = queue.Queue(maxsize=2)
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None
        if threaded:
            self.thread = threading.Thread(target=self._run, name="harpnext-write", daemon=True)
            self.thread.start()

    def _run(self) -> None:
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
            if it.copy:
                self.sink.copy(it.record)
            if pred is not None:
                mean, low = scan_uncertainty(pred.labels, pred.scores, self.threshold)
                s.scan_uncertainty.append(
                    ScanUncertainty(it.record.channel.topic, it.record.log_time, mean, low)
                )
                self.sink.add_scan(
                    LabelledScan(
                        it.record,
                        it.cloud,
                        it.topic.codec,
                        it.points,
                        pred.labels,
                        pred.scores,
                        it.frame_index,
                        getattr(pred, "entropy", None),
                        mean,
                        low,
                    )
                )
                topic = it.record.channel.topic
                s.topics[topic] = s.topics.get(topic, 0) + 1
                s.scans += 1
                s.points += int(pred.labels.shape[0])
                s.class_counts += np.bincount(pred.labels, minlength=256)
                if self.review_scans and bool((pred.labels != 255).any()):
                    self._keep_for_review(mean, topic, it.record.log_time)
        s.timings["encode_write"] += time.perf_counter() - t0
        if any(pred is not None for _, pred in job):  # progress: what is written, not what is read
            self.progress.update(job[-1][0].position, s.scans, time.perf_counter() - self.t_start)

    def _keep_for_review(self, score: float, topic: str, log_time: int) -> None:
        """Keep the ``review_scans`` lowest mean scores in a bounded heap (memory flat in log length)."""
        entry = (-score, log_time, topic, log_time)
        if len(self._review) < self.review_scans:
            heapq.heappush(self._review, entry)
        elif -score > self._review[0][0]:
            heapq.heapreplace(self._review, entry)

    def submit(self, job: list) -> None:
        if self.error is not None:
            raise self.error
        if self.thread is None:
            self._write(job)
        else:
            self.q.put(job)

    def finish(self) -> None:
        """Wait until everything submitted is written; re-raise the sink's error, if any."""
        if self.thread is not None:
            self.q.put(None)
            self.thread.join()
        if self.error is not None:
            raise self.error
        self.summary.review = sorted((-e[0], e[2], e[3]) for e in self._review)

    def close(self) -> None:
        """Stop after what is queued (used on the error path); never raises."""
        if self.thread is not None and self.thread.is_alive():
            self.error = self.error or RuntimeError("aborted")
            self.q.put(None)
            self.thread.join(timeout=30.0)


def _harpnext_metadata(
    seg,
    weights: Path,
    opts: LabelOptions,
    source,
    topics: dict[str, str],
    rules: dict[str, str],
    salvaged: str | None,
    scans: list | None = None,
    bad_messages: list | None = None,
) -> dict[str, str]:
    from harpnext import __version__
    from harpnext.data.labelsets import get_labelset

    ls = get_labelset(seg.preset.labelset)
    bad = {}
    if bad_messages:
        bad = {
            "bad_messages": json.dumps(
                [{"topic": t, "log_time": lt, "reason": r} for t, lt, r in bad_messages]
            ),
            "bad_message_count": str(len(bad_messages)),
        }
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
        "device": str(getattr(seg, "device", "")),
        "precision": str(getattr(seg, "precision", opts.precision)),
        "color_fields": (
            "rgb (PointCloud2) / red, green, blue, alpha (foxglove.PointCloud)" if opts.color else ""
        ),
        "entropy_field": "entropy (float32, 0..1)" if opts.uncertainty else "",
        "low_score_threshold": str(opts.low_score_threshold),
        "uncertainty": uncertainty_json(scans or [], opts.low_score_threshold),
        **_damage_metadata(source),
        **bad,
    }


def _damage_metadata(source) -> dict[str, str]:
    """The regions a salvaging reader skipped, as JSON (``salvage_damage``); nothing if none."""
    from pipeline.sources.damage import damage_json

    damage = getattr(source, "damage", None)
    return {"salvage_damage": damage_json(damage)} if damage else {}


def run_label(opts: LabelOptions, *, segmenter=None) -> LabelSummary:
    """Label every LiDAR scan of ``opts.input`` into ``opts.output``; raises typed errors on bad input.

    ``segmenter``: an already loaded ``Segmenter`` to reuse (the fleet loads one per worker and
    labels many logs with it); ``opts.weights`` is then only recorded, not loaded.
    """
    t_start = time.perf_counter()
    if opts.batch_size is not None and opts.batch_size < 1:
        raise InputError("--batch-size must be at least 1")
    fmt = output_format(opts.output, opts.format)
    inp, out = Path(opts.input), Path(opts.output)
    if out.exists() and inp.exists() and os.path.samefile(inp, out):
        raise InputError(f"{out}: the output would overwrite the input")
    if is_bag_folder(inp) and inp.resolve() in out.resolve().parents:
        raise InputError(f"{out}: the output would be written inside the input bag folder")
    if fmt in FOLDER_FORMATS:
        check_output_folder(out, opts.overwrite)
    else:
        check_output(out, opts.overwrite)
    # opened before the weights load, so that a useless input is refused first
    source = open_source(inp, salvage=opts.salvage, sensor_metadata=opts.sensor_metadata, fields=opts.fields)
    try:  # the source is closed whatever happens from here on
        progress = _Progress(
            bool(opts.progress) if opts.progress is not None else (not opts.quiet and sys.stderr.isatty())
        )
        say = progress.print if not opts.quiet else (lambda text: None)
        for note in getattr(source, "notes", ()):  # quirks of the input that were worked around
            say(f"note: {note}")
        try:
            if segmenter is None:
                from harpnext import Segmenter

                weights, demo = resolve_weights(opts.weights)
                segmenter = Segmenter.from_weights(
                    weights,
                    device=opts.device,
                    precision=opts.precision,
                    preset=opts.preset,
                    compile_network=opts.compile,
                )
                say(
                    f"weights: {weights}{' (bundled demo)' if demo else ''}, preset {segmenter.preset.name}, "
                    f"sha256 {(segmenter.weights_sha256 or '')[:12]}, device {segmenter.device}, "
                    f"precision {segmenter.precision}"
                    + (", compiled (each new scan size builds first: up to a minute)" if opts.compile else "")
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
    finally:
        source.close()


def io_on_threads(seg: Any, overlap: bool | None = None) -> bool:
    """Whether decoding and writing (and MCAP chunk compression) run on threads of their own,
    beside the network.

    ``overlap`` (``LabelOptions.overlap``) decides when set. By default they do when the network runs off the
    CPU (CUDA), where the CPU is free while it computes. On the CPU torch already runs a thread
    per core (or per core of a fleet worker's share): an I/O thread can only take a core from one
    of the network's threads, whose team then waits for it at the end of every parallel region
    (the network's calls ran 5-15 % slower inside a threaded job). There the job reads, encodes,
    compresses and writes on its own thread between batches: no slower than the threads on 2
    cores, with fewer threads and less memory (README, "The label job's pace and its I/O").
    """
    if overlap is not None:
        return overlap
    return str(getattr(seg, "device", "cpu")) != "cpu"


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
        preset=seg_preset,
    )
    if opts.bad_messages not in ("fail", "skip"):
        raise InputError(f"--bad-messages must be fail or skip, not {opts.bad_messages!r}")
    plan.skip_bad = opts.bad_messages == "skip"
    assembler = ScanAssembler(  # before the sink: a bad metadata file leaves nothing behind
        sensor_metadata=read_metadata_file(opts.sensor_metadata) if opts.sensor_metadata else None,
        note=notes.put,
        topics=set(opts.topics) or None,
    )
    threaded = io_on_threads(seg, opts.overlap)
    whole_chunks = False  # the input's chunks copied as they are (an MCAP into an MCAP)
    if fmt in FOLDER_FORMATS:
        sink = open_folder_sink(
            fmt, opts.output, source=source, labelset=seg_preset.labelset, overwrite=opts.overwrite
        )
    elif fmt == "mcap":
        whole_chunks = isinstance(source, McapSource)
        sink = McapSink(
            opts.output,
            profile=source.profile,
            library=f"harpnext {__version__}",
            compression=opts.compression,
            compression_level=opts.compression_level,
            compress_threads=None if threaded else 0,  # on the CPU: inline, between batches
            overwrite=opts.overwrite,
            topic_name=labelled_suffix(opts.labelled_suffix),
            color_table=color_table(get_labelset(seg_preset.labelset).colors) if opts.color else None,
            keep_ids=whole_chunks,
            reserved_ids=source.summary_ids() if whole_chunks else (frozenset(), frozenset()),
        )
    else:
        from pipeline.sinks.parquet_sink import ParquetSink  # pyarrow: only for Parquet output

        meta = {
            "harpnext.preset": seg_preset.name,
            "harpnext.weights_sha256": seg.weights_sha256 or "",
            "harpnext.version": __version__,
            "harpnext.source": Path(opts.input).name,
            "harpnext.device": str(getattr(seg, "device", "")),
            "harpnext.precision": str(getattr(seg, "precision", opts.precision)),
            "harpnext.low_score_threshold": str(opts.low_score_threshold),
        }
        sink = ParquetSink(
            opts.output,
            dataset=Path(opts.input).stem,
            labelset=seg_preset.labelset,
            class_names=seg.class_names,
            extra_metadata=meta,
            overwrite=opts.overwrite,
            compression=opts.compression,
            compression_level=opts.compression_level,
            pose_for=pose_lookup(source, tf_poses_for(source, opts.input, opts.salvage, notes.put)),
        )
    q: queue.Queue = queue.Queue(maxsize=opts.queue_size or 4 * opts.batch_size + 4)
    stop = threading.Event()
    decoded = None if threaded else _decoded(source, plan, summary.timings, assembler, stop, whole_chunks)
    thread = None
    try:  # a Ctrl-C while the threads start must not leave the sink's temporary file behind
        if threaded:
            thread = threading.Thread(
                target=_decode_loop,
                args=(source, plan, q, stop, summary.timings, assembler, whole_chunks),
                name="harpnext-decode",
                daemon=True,
            )
            thread.start()
        writer = _Writer(
            sink,
            summary,
            progress,
            t_start,
            opts.review_scans,
            opts.low_score_threshold,
            threaded=threaded,
        )
    except BaseException:
        stop.set()
        sink.abort()
        raise

    def next_item() -> Any:  # an _Item, _END or the exception the reading raised
        if decoded is None:
            return q.get()
        try:
            return next(decoded, _END)
        except Exception as exc:  # noqa: BLE001 - decided below, as the decode thread's errors are
            return exc

    pending: list[_Item] = []
    n_pending = 0

    def flush() -> None:
        nonlocal n_pending
        scans = [it for it in pending if it.points is not None]
        t0 = time.perf_counter()
        batch = [it.points for it in scans]
        preds = (
            (seg.predict(batch, uncertainty=True) if opts.uncertainty else seg.predict(batch))
            if scans
            else []
        )
        summary.timings["predict"] += time.perf_counter() - t0
        by_id = {id(it): p for it, p in zip(scans, preds, strict=False)}
        writer.submit([(it, by_id.get(id(it))) for it in pending])
        pending.clear()
        n_pending = 0

    try:
        while True:
            item = next_item()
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
        summary.bad_messages = list(plan.bad)
        if getattr(source, "damage", None):
            summary.damage = list(source.damage)
            summary.salvaged_at = summary.salvaged_at or f"byte {source.damage[0].start}"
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
                f"{opts.input}: no point clouds to label (sensor_msgs/PointCloud2, foxglove.PointCloud, "
                "velodyne_msgs/VelodyneScan or Ouster PacketMsg packets); "
                f"topics: {kinds or 'none'}"
            )
        t0 = time.perf_counter()
        topics = sink.labelled_topics or {t: t for t in summary.topics}
        meta = _harpnext_metadata(
            seg,
            Path(weights),
            opts,
            source,
            topics,
            plan.rules,
            summary.salvaged_at,
            summary.scan_uncertainty,
            plan.bad,
        )
        sensors = {t: d.as_dict() for t, d in assembler.describe().items()}
        sensors.update(getattr(source, "sensors", {}))
        if sensors:
            meta["sensors"] = json.dumps(sensors)
        sink.commit(meta)
        summary.timings["encode_write"] += time.perf_counter() - t0
        summary.messages = sink.messages
    except BaseException:
        stop.set()
        writer.close()
        sink.abort()
        raise
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=5.0)
    summary.wall_s = time.perf_counter() - t_start
    if not opts.quiet:
        progress.close()
        say(summary.format())
    return summary
