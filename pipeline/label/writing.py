"""Writing batches: every item copied in log order, each labelled scan right after its message.

Off the CPU the writing runs on a write thread of its own (at most two batches wait for it), so
the device never waits on the encoding and compression; on the CPU it runs in the caller's thread.
Counts the summary's scans, points, classes and per-scan uncertainty as it writes.
"""

from __future__ import annotations

import heapq
import queue
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from pipeline.label.options import LabelSummary
from pipeline.label.plan import _Item
from pipeline.label.progress import _Progress
from pipeline.label.uncertainty import ScanUncertainty, scan_uncertainty
from pipeline.sinks import Sink

if TYPE_CHECKING:
    from harpnext.inference.segmenter import Prediction

#: one batch: each item in log order with the network's result for it (None: copied only)
Job = list[tuple[_Item, "Prediction | None"]]


class _Writer:
    """Encodes and writes batches in order: on its own thread (``threaded``) or in the caller's.

    Threaded, at most two batches wait for it, so the device never waits on zstd, and an error in
    the sink is re-raised in the main thread at the next ``submit`` or at ``finish``.
    """

    def __init__(
        self,
        sink: Sink,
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
        self.q: queue.Queue[Job | None] = queue.Queue(maxsize=2)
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

    def _write(self, job: Job) -> None:
        s, t0 = self.summary, time.perf_counter()
        for it, pred in job:
            if it.copy:
                self.sink.copy(it.record)
            if pred is not None:
                self._write_scan(it, pred)
        s.timings["encode_write"] += time.perf_counter() - t0
        if any(pred is not None for _, pred in job):  # progress: what is written, not what is read
            self.progress.update(job[-1][0].position, s.scans, time.perf_counter() - self.t_start)

    def _write_scan(self, it: _Item, pred: Prediction) -> None:
        """One labelled scan into the sink, and into the summary's counts."""
        s = self.summary
        mean, low = scan_uncertainty(pred.labels, pred.scores, self.threshold)
        scan = it.labelled(pred.labels, pred.scores, getattr(pred, "entropy", None), mean, low)
        topic, log_time = scan.record.channel.topic, scan.record.log_time
        s.scan_uncertainty.append(ScanUncertainty(topic, log_time, mean, low))
        self.sink.add_scan(scan)
        s.topics[topic] = s.topics.get(topic, 0) + 1
        s.scans += 1
        s.points += int(pred.labels.shape[0])
        s.class_counts += np.bincount(pred.labels, minlength=256)
        if self.review_scans and bool((pred.labels != 255).any()):
            self._keep_for_review(mean, topic, log_time)

    def _keep_for_review(self, score: float, topic: str, log_time: int) -> None:
        """Keep the ``review_scans`` lowest mean scores in a bounded heap (memory flat in log length)."""
        entry = (-score, log_time, topic, log_time)
        if len(self._review) < self.review_scans:
            heapq.heappush(self._review, entry)
        elif -score > self._review[0][0]:
            heapq.heapreplace(self._review, entry)

    def submit(self, job: Job) -> None:
        """Write ``job`` (threaded: queue it); re-raises an error the write thread met earlier."""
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
