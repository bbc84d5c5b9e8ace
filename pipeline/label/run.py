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

The pieces live beside this module: ``options`` (what is asked, what was done), ``plan`` (per
topic: labelled or not, the intensity rule), ``reading``, ``batching``, ``writing``, ``metadata``
(the ``harpnext`` record), ``network`` (weights and batch size) and ``progress`` (the bar).
"""

from __future__ import annotations

import os
import queue
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from harpnext.atomic import remove_own_temps
from harpnext.errors import InputError
from pipeline.errors import CorruptLogError, LogError
from pipeline.label.batching import Batches
from pipeline.label.fusion_stage import OfflineStage, label_stage, offline_metadata
from pipeline.label.metadata import _harpnext_metadata, parquet_metadata, sensors_metadata
from pipeline.label.network import load_network, with_batch_size
from pipeline.label.options import LabelOptions, LabelSummary
from pipeline.label.plan import TopicPlan
from pipeline.label.progress import _Progress
from pipeline.label.reading import Reader
from pipeline.label.writing import _Writer
from pipeline.object_store import is_url
from pipeline.packets.assembler import ScanAssembler, read_metadata_file
from pipeline.sinks import Sink, check_output, open_sink, output_format
from pipeline.sinks.atomic_folder import check_output_folder
from pipeline.sinks.base import FOLDER_FORMATS
from pipeline.sinks.factory import copies_chunks
from pipeline.sources import open_source
from pipeline.sources.base import Source
from pipeline.sources.containers import is_bag_folder
from pipeline.tf.messages import tf_poses_for

if TYPE_CHECKING:
    from harpnext import Segmenter


def run_label(opts: LabelOptions, *, segmenter: Segmenter | None = None) -> LabelSummary:
    """Label every LiDAR scan of ``opts.input`` into ``opts.output``; raises typed errors on bad input.

    ``segmenter``: an already loaded ``Segmenter`` to reuse (the fleet loads one per worker and
    labels many logs with it); ``opts.weights`` is then only recorded, not loaded.
    """
    t_start = time.perf_counter()
    fmt = _checked_output_format(opts)
    # opened before the weights load, so that a useless input is refused first
    source = open_source(
        opts.input,  # a URL string stays one (an object-store MCAP read in place)
        salvage=opts.salvage,
        sensor_metadata=opts.sensor_metadata,
        fields=opts.fields,
        velodyne=opts.velodyne(),
    )
    try:  # the source is closed whatever happens from here on
        progress = _Progress(
            bool(opts.progress) if opts.progress is not None else (not opts.quiet and sys.stderr.isatty())
        )
        say = progress.print if not opts.quiet else _say_nothing
        for note in getattr(source, "notes", ()):  # quirks of the input that were worked around
            say(f"note: {note}")
        try:
            seg, weights = load_network(opts, segmenter, say)
            job = _prepare(with_batch_size(opts, seg), fmt, source, seg, weights, progress, say, t_start)
            return _run(job)
        finally:
            progress.close()
    except BaseException:
        if not is_url(opts.output):  # a Ctrl-C before the sink could abort its temporary output
            remove_own_temps(Path(opts.output))
        raise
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


def _say_nothing(text: str) -> None:
    """``say`` of a quiet job."""


def _checked_output_format(opts: LabelOptions) -> str:
    """The output format, once the batch size and the output path are acceptable (InputError if not)."""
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
        check_output(opts.output, opts.overwrite)  # a URL string: an object-store key
    return fmt


@dataclass
class _Job:
    """One job's parts, built before its first record is read."""

    opts: LabelOptions
    batch_size: int
    source: Source
    seg: Segmenter
    weights: Path
    summary: LabelSummary
    notes: queue.Queue[str]  # what the decode side has to say, said by the main thread
    plan: TopicPlan
    assembler: ScanAssembler
    threaded: bool  # decoding and writing on threads of their own (io_on_threads)
    chunks: bool  # the input's chunks copied whole (an MCAP into an MCAP)
    sink: Sink
    progress: _Progress
    say: Callable[[str], None]
    t_start: float

    def say_notes(self) -> None:
        """Say the notes queued so far (topic decisions, warnings) in the main thread."""
        while not self.notes.empty():
            self.say(self.notes.get())


def _run(job: _Job) -> LabelSummary:
    """The job once its source is open and its network loaded: read, label, write, check, commit."""
    reader, writer = _start_io(job)
    try:
        batches = label_stage(
            job.opts,
            job.seg,
            writer,
            job.batch_size,
            job.summary.timings,
            job.source,
            job.say,
            views=job.opts.tta,
            neighbours=job.opts.temporal,
        )
        _label_every_item(job, reader, batches)
        _finish_writing(job, writer)
        _refuse_nothing_labelled(job)
        _commit(job, offline_metadata(batches))
    except BaseException:
        reader.stop.set()
        writer.close()
        job.sink.abort()
        raise
    finally:
        reader.close()
    return _report(job)


def _prepare(
    opts: LabelOptions,
    fmt: str,
    source: Source,
    seg: Segmenter,
    weights: Path,
    progress: _Progress,
    say: Callable[[str], None],
    t_start: float,
) -> _Job:
    """The summary, the topic plan, the packet assembler and the sink; refuses bad options first."""
    assert opts.batch_size is not None  # with_batch_size
    summary = LabelSummary(
        output=Path(opts.output),
        class_names=tuple(seg.class_names),
        weights=str(weights),
        weights_sha256=seg.weights_sha256,
    )
    notes: queue.Queue[str] = queue.Queue()
    plan = _topic_plan(opts, seg, notes.put)
    assembler = ScanAssembler(  # before the sink: a bad metadata file leaves nothing behind
        sensor_metadata=read_metadata_file(opts.sensor_metadata) if opts.sensor_metadata else None,
        note=notes.put,
        topics=set(opts.topics) or None,
        velodyne=opts.velodyne(),
    )
    threaded = io_on_threads(seg, opts.overlap)
    sink = _open_sink(opts, fmt, source, seg, threaded, notes.put)
    return _Job(
        opts=opts,
        batch_size=opts.batch_size,
        source=source,
        seg=seg,
        weights=weights,
        summary=summary,
        notes=notes,
        plan=plan,
        assembler=assembler,
        threaded=threaded,
        chunks=copies_chunks(fmt, source),
        sink=sink,
        progress=progress,
        say=say,
        t_start=t_start,
    )


def _topic_plan(opts: LabelOptions, seg: Segmenter, note: Callable[[str], None]) -> TopicPlan:
    """The topic plan for the job's topics and intensity options; refuses an unknown --bad-messages."""
    plan = TopicPlan(
        tuple(opts.topics),
        seg.preset.intensity_max,
        opts.intensity_scale,
        opts.labelled_suffix,
        note,
        preset=seg.preset,
    )
    if opts.bad_messages not in ("fail", "skip"):
        raise InputError(f"--bad-messages must be fail or skip, not {opts.bad_messages!r}")
    plan.skip_bad = opts.bad_messages == "skip"
    return plan


def _open_sink(
    opts: LabelOptions, fmt: str, source: Source, seg: Segmenter, threaded: bool, note: Callable[[str], None]
) -> Sink:
    """The output's sink (:func:`pipeline.sinks.open_sink`) with the job's options."""
    return open_sink(
        opts.output,
        format=fmt,
        source=source,
        labelset=seg.preset.labelset,
        class_names=seg.class_names,
        overwrite=opts.overwrite,
        compression=opts.compression,
        compression_level=opts.compression_level,
        compress_threads=None if threaded else 0,  # on the CPU: inline, between batches
        labelled_topic_suffix=opts.labelled_suffix,
        color=opts.color,
        dataset=Path(opts.input).stem,
        extra_metadata=parquet_metadata(seg, opts),
        read_tf=lambda: tf_poses_for(source, opts.input, opts.salvage, note),
    )


def _start_io(job: _Job) -> tuple[Reader, _Writer]:
    """The reader and the writer, on threads of their own when the job's I/O runs beside the device."""
    reader = Reader(
        job.source,
        job.plan,
        job.summary.timings,
        job.assembler,
        chunks=job.chunks,
        threaded=job.threaded,
        queue_size=job.opts.queue_size or 4 * job.batch_size + 4,
    )
    try:  # a Ctrl-C while the threads start must not leave the sink's temporary file behind
        reader.start()
        writer = _Writer(
            job.sink,
            job.summary,
            job.progress,
            job.t_start,
            job.opts.review_scans,
            job.opts.low_score_threshold,
            threaded=job.threaded,
        )
    except BaseException:
        reader.stop.set()
        job.sink.abort()
        raise
    return reader, writer


def _label_every_item(job: _Job, reader: Reader, batches: Batches | OfflineStage) -> None:
    """Every item of the log through the batches, the decode side's notes said on the way.

    An error the reading raised is re-raised here; under --salvage a corrupt log ends the reading.
    """
    while True:
        item = reader.next_item()
        job.say_notes()
        if item is None:
            break
        if isinstance(item, BaseException):
            _stop_at_damage(job, item)
            break
        batches.add(item)
    batches.flush()


def _stop_at_damage(job: _Job, exc: BaseException) -> None:
    """Record where a --salvage job met a corrupt log; any other error is raised."""
    if not (job.opts.salvage and isinstance(exc, CorruptLogError)):
        raise exc
    job.summary.salvaged_at = exc.where or "unknown position"
    job.summary.salvage_reason = exc.message.removeprefix(f"{job.opts.input}: ")  # said in the summary


def _finish_writing(job: _Job, writer: _Writer) -> None:
    """Wait for the writer, then note what was skipped: bad messages, damaged regions."""
    writer.finish()
    summary = job.summary
    summary.bad_messages = list(job.plan.bad)
    damage = getattr(job.source, "damage", None)
    if damage:
        summary.damage = list(damage)
        summary.salvaged_at = summary.salvaged_at or f"byte {damage[0].start}"
    job.progress.update(1.0, summary.scans, time.perf_counter() - job.t_start)
    job.say_notes()


def _refuse_nothing_labelled(job: _Job) -> None:
    """LogError for a named topic the log lacks, or for a log with no cloud labelled."""
    plan, inp = job.plan, job.opts.input
    missing = sorted(plan.named - set(plan.seen_topics))
    if missing:
        raise LogError(
            f"topic(s) not in {inp}: {', '.join(missing)} "
            f"(topics: {', '.join(sorted(plan.seen_topics)) or 'none'})"
        )
    salvaged = job.summary.salvage_line()
    if job.summary.scans == 0 and salvaged:
        raise LogError(f"{inp}: {salvaged}")
    if job.summary.scans == 0:
        kinds = ", ".join(f"{t} ({s or 'schemaless'})" for t, s in sorted(plan.seen_topics.items()))
        raise LogError(
            f"{inp}: no point clouds to label (sensor_msgs/PointCloud2, foxglove.PointCloud, "
            "velodyne_msgs/VelodyneScan or Ouster PacketMsg packets); "
            f"topics: {kinds or 'none'}"
        )


def _commit(job: _Job, offline: dict[str, str]) -> None:
    """The ``harpnext`` metadata record written and the output moved into place."""
    t0 = time.perf_counter()
    summary, sink = job.summary, job.sink
    topics = sink.labelled_topics or {t: t for t in summary.topics}
    meta = _harpnext_metadata(
        job.seg,
        Path(job.weights),
        job.opts,
        job.source,
        topics,
        job.plan.rules,
        summary.salvaged_at,
        summary.scan_uncertainty,
        job.plan.bad,
    )
    meta.update(sensors_metadata(job.assembler, job.source))
    meta.update(offline)  # --tta / --temporal settings and pose sources (none for a plain job)
    sink.commit(meta)
    summary.timings["encode_write"] += time.perf_counter() - t0
    summary.messages = sink.messages


def _report(job: _Job) -> LabelSummary:
    """The summary with its wall time; said (after the bar closes) unless the job is quiet."""
    job.summary.wall_s = time.perf_counter() - job.t_start
    if not job.opts.quiet:
        job.progress.close()
        job.say(job.summary.format())
    return job.summary
