"""What the dataset converters share: frame/sequence jobs, file validation, the worker pool, progress,
summary.

A converter turns its dataset's layout into ``SequenceJob``s (one per scene / sequence, with the paths and
pose of every frame) in the main process; workers then read one frame at a time (memory stays flat) and
write one sequence file each through ``harpnext.data.DatasetWriter``. A finished sequence file is never
rewritten, so re-running a conversion resumes it.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpnext.data import DatasetWriter
from harpnext.data.labelsets import LabelSet
from harpnext.errors import InputError
from pipeline.progress import ProgressBar

if TYPE_CHECKING:
    from multiprocessing.queues import Queue

META_SKIPPED = "harpnext.convert.skipped"


class BadScan(Exception):
    """A frame whose files fail validation; it is reported and skipped, the conversion goes on."""


@dataclass(frozen=True)
class Frame:
    """One scan to convert: its files, time and sensor-to-world pose (None where unknown)."""

    index: int
    timestamp_ns: int
    points_path: str
    labels_path: str | None = None
    pose: np.ndarray | None = None
    token: str | None = None  # nuScenes lidar sample_data token (kept for the lidarseg submission)


@dataclass
class SequenceJob:
    """All frames of one output sequence file. ``skipped`` holds frames already rejected while planning."""

    split: str
    sequence: str
    frames: list[Frame]
    skipped: list[tuple[int, str]] = field(default_factory=list)


@dataclass
class LoadedScan:
    points: np.ndarray  # (N, 4) float32
    labels: np.ndarray | None  # (N,) uint8 class ids
    ring: np.ndarray | None = None


@dataclass
class SequenceResult:
    split: str
    sequence: str
    scans: int
    points: int
    skipped: list[tuple[int, str]]
    resumed: bool = False


# --- file readers ---------------------------------------------------------------------------------


def read_float_records(path: str | Path, width: int) -> np.ndarray:
    """A binary file of float32 records, ``width`` values each, as (N, width); ``BadScan`` if it is not."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        raise BadScan(f"{path}: missing") from None
    record = 4 * width
    if size == 0:
        raise BadScan(f"{path}: empty file")
    if size % record:
        raise BadScan(f"{path}: truncated ({size} bytes is not a multiple of {record}-byte points)")
    try:
        data = np.fromfile(path, dtype="<f4").reshape(-1, width)
    except OSError as exc:
        raise BadScan(f"{path}: unreadable ({exc})") from None
    if not np.isfinite(data[:, :4]).all():
        raise BadScan(f"{path}: points contain NaN or inf")
    return data


def read_int_records(path: str | Path, dtype: str, expected: int) -> np.ndarray:
    """A binary file of ``expected`` integers of ``dtype``; ``BadScan`` on a missing file or another count."""
    path = Path(path)
    itemsize = np.dtype(dtype).itemsize
    try:
        size = path.stat().st_size
    except OSError:
        raise BadScan(f"{path}: label file missing") from None
    if size % itemsize:
        raise BadScan(f"{path}: truncated ({size} bytes is not a multiple of {itemsize})")
    if size // itemsize != expected:
        raise BadScan(f"{path}: {size // itemsize} labels for {expected} points")
    return np.fromfile(path, dtype=dtype)


# --- running jobs ---------------------------------------------------------------------------------

_progress_queue: Queue[int] | None = None


def _init_worker(q: Queue[int]) -> None:  # pragma: no cover - runs in worker processes
    global _progress_queue
    _progress_queue = q


def run_sequence(
    job: SequenceJob,
    out: str,
    labelset: str,
    dataset: str,
    frame_id: str,
    load: Callable[[Frame], LoadedScan],
    tick: Callable[[], None] | None = None,
) -> SequenceResult:
    """Convert one sequence into ``out/<split>/<sequence>.parquet`` (atomic), skipping bad frames."""
    writer = DatasetWriter(out, labelset=labelset, dataset=dataset)
    skipped = list(job.skipped)
    tick = tick or (lambda: _progress_queue.put(1) if _progress_queue is not None else None)
    with writer.sequence(split=job.split, sequence=job.sequence) as seq:
        for frame in job.frames:
            try:
                scan = load(frame)
                seq.add(
                    frame_index=frame.index,
                    timestamp_ns=frame.timestamp_ns,
                    frame_id=frame_id,
                    points=scan.points,
                    labels=scan.labels,
                    ring=scan.ring,
                    pose=frame.pose,
                )
            except (BadScan, InputError) as exc:
                skipped.append((frame.index, str(exc)))
            tick()
        seq.metadata[META_SKIPPED] = json.dumps(skipped)
        tokens = {str(f.index): f.token for f in job.frames if f.token}
        if tokens:  # read back by pipeline.sources.dataset_source (META_TOKENS)
            seq.metadata["harpnext.lidar_tokens"] = json.dumps(tokens)
    return SequenceResult(job.split, job.sequence, seq.stats.scans, seq.stats.points, skipped)


def _resumed(writer: DatasetWriter, job: SequenceJob) -> SequenceResult:
    """The result of a sequence finished by an earlier run, read back from its file's metadata."""
    path = writer.path(job.split, job.sequence)
    try:
        meta = pq.read_metadata(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(
            f"{path}: existing sequence file is unreadable ({exc}); delete it to convert it again"
        ) from None
    kv = meta.metadata or {}
    skipped = [tuple(s) for s in json.loads(kv.get(META_SKIPPED.encode(), b"[]"))]
    stats = json.loads(kv.get(b"harpnext.stats", b'{"points": 0}'))
    return SequenceResult(
        job.split,
        job.sequence,
        meta.num_rows,  # scans: one row per scan, whatever the row grouping
        int(stats.get("points", 0)),
        skipped,
        resumed=True,
    )


def warn(text: str) -> None:
    """Warnings always reach stderr (``--quiet`` silences progress only)."""
    print(f"warning: {text}", file=sys.stderr, flush=True)


def run_jobs(
    jobs: list[SequenceJob],
    out: Path,
    labelset: LabelSet,
    dataset: str,
    frame_id: str,
    load: Callable[[Frame], LoadedScan],
    workers: int = 1,
    quiet: bool = False,
) -> list[SequenceResult]:
    """Run every job not already finished under ``out``, on ``workers`` processes; report bad frames."""
    writer = DatasetWriter(out, labelset=labelset.name, dataset=dataset)  # checks out before any work
    results: list[SequenceResult] = []
    todo: list[SequenceJob] = []
    for job in jobs:
        if writer.has_sequence(job.split, job.sequence):
            results.append(_resumed(writer, job))
        else:
            todo.append(job)
    progress = ProgressBar("converting scans", sum(len(j.frames) for j in todo), quiet=quiet)
    if results:
        progress.print(f"{len(results)} sequence(s) already converted in {out}: skipping them")

    def finished(result: SequenceResult) -> None:
        results.append(result)
        for frame, reason in result.skipped:
            progress.warn(f"{result.sequence} frame {frame} skipped: {reason}")
        progress.print(
            f"{result.split}/{result.sequence}: {result.scans} scans"
            + (f", {len(result.skipped)} skipped" if result.skipped else "")
        )

    try:
        _run(todo, _Target(str(out), labelset.name, dataset, frame_id, load), workers, progress, finished)
    except OSError as exc:  # the output cannot be written (permissions, full disk): not a bug
        raise InputError(f"cannot write {out}: {exc}") from None
    finally:
        progress.close()
    order = {(j.split, j.sequence): k for k, j in enumerate(jobs)}
    return sorted(results, key=lambda r: order[(r.split, r.sequence)])


@dataclass(frozen=True)
class _Target:
    """Where and how every sequence of a conversion is written (what ``run_sequence`` takes besides the
    job)."""

    out: str
    labelset: str
    dataset: str
    frame_id: str
    load: Callable[[Frame], LoadedScan]

    def convert(self, job: SequenceJob, tick: Callable[[], None] | None = None) -> SequenceResult:
        """:func:`run_sequence` of ``job`` into this target (picklable: the worker processes run it)."""
        return run_sequence(job, self.out, self.labelset, self.dataset, self.frame_id, self.load, tick)


def _run(
    todo: list[SequenceJob],
    target: _Target,
    workers: int,
    progress: ProgressBar,
    finished: Callable[[SequenceResult], None],
) -> None:
    """Convert ``todo`` in this process, or on a pool of ``workers`` processes that report each frame."""
    if workers <= 1 or len(todo) <= 1:
        for job in todo:
            finished(target.convert(job, progress.advance))
        return
    # forkserver (spawn off Linux): workers never inherit the parent's threads or open files
    ctx = mp.get_context("forkserver" if sys.platform.startswith("linux") else "spawn")
    q: Queue[int] = ctx.Queue()
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_init_worker, initargs=(q,)
    )
    try:
        pending = {pool.submit(target.convert, job) for job in todo}
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(q, progress)
            for fut in done:
                finished(fut.result())  # a worker's unexpected error propagates here
        _drain(q, progress)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)  # Ctrl-C: workers drop their temp files and stop
        raise
    pool.shutdown(wait=True)


def _drain(q: Queue[int], progress: ProgressBar) -> None:
    """Advance the progress bar by the frames the workers have reported so far."""
    while True:
        try:
            progress.advance(q.get_nowait())
        except queue.Empty:
            return


# --- summary --------------------------------------------------------------------------------------


def format_summary(title: str, results: list[SequenceResult], manifest: dict) -> str:
    """The end-of-run report: scans per split, skipped frames, and the class histogram of the dataset."""
    lines = [title]
    per_split: dict[str, list[int]] = {}
    for r in results:
        s = per_split.setdefault(r.split, [0, 0, 0])
        s[0] += 1
        s[1] += r.scans
        s[2] += len(r.skipped)
    for split, (nseq, nscan, nskip) in sorted(per_split.items()):
        lines.append(f"  {split:<8} {nseq:>5} sequences {nscan:>8} scans {nskip:>6} skipped")
    skipped = sum(len(r.skipped) for r in results)
    resumed = sum(r.resumed for r in results)
    lines.append(
        f"  total    {len(results):>5} sequences {sum(r.scans for r in results):>8} scans "
        f"{skipped:>6} skipped" + (f" ({resumed} sequences from an earlier run)" if resumed else "")
    )
    hist = manifest.get("histogram", {})
    labelled = sum(hist.values()) + manifest.get("ignored", 0)
    lines.append(f"class histogram of {manifest.get('labelset')} over the whole dataset (labelled points):")
    width = max([len(n) for n in hist] + [7])
    for name, count in [*list(hist.items()), ("ignored", manifest.get("ignored", 0))]:
        share = 100.0 * count / labelled if labelled else 0.0
        lines.append(f"  {name:<{width}} {count:>14,} {share:6.2f}%")
    return "\n".join(lines)


def skipped_entries(results: list[SequenceResult]) -> list[dict]:
    """The skipped frames of every sequence, as the manifest records them."""
    return [{"sequence": r.sequence, "frame": int(f), "reason": why} for r in results for f, why in r.skipped]


def parse_names(values: list[str] | None) -> list[str] | None:
    """``--scenes a,b --scenes c`` -> [a, b, c]; None if not given."""
    if not values:
        return None
    names = [v.strip() for value in values for v in value.split(",") if v.strip()]
    return names or None


def iter_json_array(path: Path, chunk_size: int = 1 << 20) -> Iterator[dict]:
    """Stream the objects of a top-level JSON array without loading the whole file (nuScenes tables
    are GBs)."""
    with open(path, encoding="utf-8") as f:
        reader = _ArrayReader(path, f, chunk_size)
        reader.open_array()
        first = True
        while reader.next_item(first):
            first = False
            yield reader.row()


class _ArrayReader:
    """A cursor over a JSON array read ``chunk_size`` characters at a time; what is consumed is dropped."""

    def __init__(self, path: Path, f: TextIO, chunk_size: int) -> None:
        self._path, self._f, self._chunk_size = path, f, chunk_size
        self._decoder = json.JSONDecoder()
        self.buf, self.pos = "", 0

    def _more(self) -> bool:
        """Read the next chunk; False at end of file."""
        chunk = self._f.read(self._chunk_size)
        if not chunk:
            return False
        self.buf, self.pos = self.buf[self.pos :] + chunk, 0
        return True

    def _skip_ws(self) -> bool:
        """Advance past whitespace; False at end of file."""
        while True:
            while self.pos < len(self.buf) and self.buf[self.pos] in _WHITESPACE:
                self.pos += 1
            if self.pos < len(self.buf):
                return True
            if not self._more():
                return False

    def open_array(self) -> None:
        """Step into the top-level ``[``."""
        if not self._skip_ws() or self.buf[self.pos] != "[":
            raise InputError(f"{self._path}: not a JSON array")
        self.pos += 1

    def next_item(self, first: bool) -> bool:
        """Step to the next row (past its ``,`` unless ``first``); False at the closing ``]``."""
        if not self._skip_ws():
            raise InputError(f"{self._path}: truncated JSON table")
        if self.buf[self.pos] == "]":
            return False
        if not first:
            if self.buf[self.pos] != ",":
                raise InputError(f"{self._path}: corrupt JSON table")
            self.pos += 1
            if not self._skip_ws():
                raise InputError(f"{self._path}: truncated JSON table")
        return True

    def row(self) -> dict:
        """Decode the row at the cursor, reading on until it is complete."""
        while True:
            try:
                obj, end = self._decoder.raw_decode(self.buf, self.pos)
                break
            except json.JSONDecodeError:
                if not self._more():
                    raise InputError(f"{self._path}: corrupt or truncated JSON table") from None
        if not isinstance(obj, dict):
            raise InputError(f"{self._path}: table rows must be JSON objects")
        self.pos = end
        return obj


_WHITESPACE = " \t\r\n"
