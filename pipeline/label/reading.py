"""Reading the log into items: each record decoded by the topic plan, in log order.

Off the CPU the reading runs on a decode thread that fills a bounded queue, so the device never
waits on the log; on the CPU the main thread reads between batches (see
:func:`pipeline.label.run.io_on_threads`). :class:`Reader` gives the main thread the items either way.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator

from pipeline.label.plan import TopicPlan, _Item
from pipeline.packets.assembler import ScanAssembler
from pipeline.sources import Record
from pipeline.sources.base import Source
from pipeline.sources.mcap_source import McapSource

#: put into the queue after the log's last item
_END = object()


def _put(q: queue.Queue[object], item: object, stop: threading.Event) -> bool:
    """Put ``item`` into ``q`` once it has room; False when ``stop`` is set first."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _records(source: Source, chunks: bool) -> Iterator[Record]:
    """The source's records; an MCAP source's chunks among them when ``chunks``."""
    if chunks and isinstance(source, McapSource):
        return source.records(chunks=True)
    return source.records()


def _decoded(
    source: Source,
    plan: TopicPlan,
    timings: dict[str, float],
    assembler: ScanAssembler,
    stop: threading.Event,
    chunks: bool = False,
) -> Iterator[_Item]:
    """The log's items in order: each record, then the clouds its packets completed (not copied).

    ``chunks``: an MCAP source also yields its chunks whole, for an MCAP sink to copy as they are.
    Adds the time spent reading and decoding to ``timings["read_decode"]`` (not the consumer's).
    """
    records = _records(source, chunks)
    while not stop.is_set():
        t0 = time.perf_counter()
        rec = next(records, None)
        if rec is None:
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
        yield from _held_clouds(plan, timings, assembler)


def _held_clouds(plan: TopicPlan, timings: dict[str, float], assembler: ScanAssembler) -> list[_Item]:
    """The clouds the assembler still holds at the end of the log, as items labelled but not copied."""
    t0 = time.perf_counter()
    items = []
    for cloud in assembler.finish():
        extra = plan.prepare(cloud)
        extra.copy = False
        items.append(extra)
    timings["read_decode"] += time.perf_counter() - t0
    return items


def _decode_loop(
    source: Source,
    plan: TopicPlan,
    q: queue.Queue[object],
    stop: threading.Event,
    timings: dict[str, float],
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


class Reader:
    """The log's items for the main thread, in order: from the decode thread's bounded queue
    (``threaded``), or read inline at each :meth:`next_item`."""

    def __init__(
        self,
        source: Source,
        plan: TopicPlan,
        timings: dict[str, float],
        assembler: ScanAssembler,
        *,
        chunks: bool,
        threaded: bool,
        queue_size: int,
    ):
        self.stop = threading.Event()
        self.queue: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self._args = (source, plan, self.queue, self.stop, timings, assembler, chunks)
        self._inline = None if threaded else _decoded(source, plan, timings, assembler, self.stop, chunks)
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the decode thread (threaded); nothing to start otherwise."""
        if self._inline is None:
            thread = threading.Thread(
                target=_decode_loop, args=self._args, name="harpnext-decode", daemon=True
            )
            thread.start()
            self.thread = thread

    def next_item(self) -> _Item | BaseException | None:
        """The next item, None after the last, or the exception the reading raised."""
        got = self.queue.get() if self._inline is None else self._read_inline()
        if got is _END:
            return None
        assert isinstance(got, _Item | BaseException)
        return got

    def _read_inline(self) -> object:
        assert self._inline is not None
        try:
            return next(self._inline, _END)
        except Exception as exc:  # noqa: BLE001 - decided by the caller, as the decode thread's errors are
            return exc

    def close(self) -> None:
        """Stop the reading; give the decode thread a few seconds to end."""
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=5.0)
