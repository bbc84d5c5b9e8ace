"""The local engine: ``--workers N`` processes on this machine, each with its own loaded model.

Built on ``concurrent.futures.ProcessPoolExecutor`` (spawned processes, so torch and its threads
start clean). The driver keeps at most one log per worker in flight, so the next log (largest
first) goes to whichever worker finishes first. A worker that dies breaks the pool: every log in
flight is reported as a lost worker (a transient failure the driver retries) and a new pool is
started. Workers ask the kernel to kill them when the driver dies (Linux), so a ``kill -9`` of the
driver leaves no process writing into OUT.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

from pipeline.fleet.job import WORKER_LOST, Outcome, Task, Worker
from pipeline.label import LabelOptions

if TYPE_CHECKING:
    from multiprocessing.queues import Queue

_WORKER: Worker | None = None
_INIT_ERROR: BaseException | None = None
_BUSY = False  # a log in hand: a stop request interrupts it (its upload aborted, its temp removed)
ABORT_GRACE_S = 5.0  # how long an interrupted run waits for its workers to drop their logs


def _on_stop(signum: int, frame: object) -> None:
    """SIGTERM from the driver: drop the log in hand (KeyboardInterrupt unwinds it), or just exit."""
    if _BUSY:
        raise KeyboardInterrupt("stopped by the fleet driver")
    os._exit(0)


def _signals() -> None:
    """Ctrl-C is the driver's to act on; the driver stops a worker with SIGTERM (``LocalEngine.abort``)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_stop)


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        with contextlib.suppress(OSError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _init(template: LabelOptions, out_root: str, fmt: str, devices: Queue[str], threads: int) -> None:
    global _WORKER, _INIT_ERROR
    _die_with_parent()
    _signals()
    import dataclasses

    import torch

    from harpnext.inference.allocator import retain_freed_memory

    retain_freed_memory()
    torch.set_num_threads(max(threads, 1))
    try:
        device = devices.get_nowait()
    except Exception:  # noqa: BLE001 - queue empty (a replacement pool reuses the first device)
        device = template.device
    try:
        _WORKER = Worker(dataclasses.replace(template, device=device), out_root, fmt)
    except BaseException as exc:  # noqa: BLE001 - reported on the first task, where the driver sees it
        _INIT_ERROR = exc


def _label(task: Task) -> Outcome:
    global _BUSY
    if _INIT_ERROR is not None:
        raise _INIT_ERROR
    assert _WORKER is not None
    _BUSY = True
    try:
        return _WORKER.label(task)
    finally:
        _BUSY = False


def worker_devices(device: str, workers: int) -> list[str]:
    """One device string per worker: CUDA devices round-robin when the device is auto/cuda."""
    import torch

    n = torch.cuda.device_count() if device in ("auto", "cuda") else 0
    if n == 0:
        return [device] * workers
    return [f"cuda:{i % n}" for i in range(workers)]


def default_workers(device: str) -> int:
    """One worker per CUDA device when the device is auto/cuda, else one."""
    import torch

    return max(torch.cuda.device_count() if device in ("auto", "cuda") else 0, 1)


class LocalEngine:
    """``workers`` spawned processes; ``submit`` / ``wait`` as the driver in ``pipeline.fleet.run`` uses."""

    name = "local"

    def __init__(
        self, template: LabelOptions, out_root: str, fmt: str, *, workers: int, cpus_per_worker: int = 0
    ):
        self.template, self.out_root, self.fmt = template, out_root, fmt
        self.slots = workers
        self.threads = cpus_per_worker or max((os.cpu_count() or 1) // workers, 1)
        self.devices = worker_devices(template.device, workers)
        self.pool: cf.ProcessPoolExecutor | None = None
        self.inflight: dict[cf.Future, Task] = {}

    def _pool(self) -> cf.ProcessPoolExecutor:
        if self.pool is None:
            ctx = mp.get_context("spawn")
            devices = ctx.Queue()
            for d in self.devices:
                devices.put(d)
            self.pool = cf.ProcessPoolExecutor(
                self.slots,
                mp_context=ctx,
                initializer=_init,
                initargs=(self.template, self.out_root, self.fmt, devices, self.threads),
            )
        return self.pool

    def capacity(self) -> int:
        """Logs that can run at once: one per worker process."""
        return self.slots

    def submit(self, task: Task) -> None:
        self.inflight[self._pool().submit(_label, task)] = task

    def wait(self, timeout: float) -> list[tuple[Task, Outcome]]:
        """The outcomes that ended within ``timeout`` (nothing running: a sleep of ``timeout``)."""
        if not self.inflight:
            time.sleep(timeout)
            return []
        done, _ = cf.wait(list(self.inflight), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        out, broken = [], False
        for fut in done:
            task = self.inflight.pop(fut)
            try:
                out.append((task, fut.result()))
            except BrokenProcessPool:
                broken = True
                out.append((task, Outcome(WORKER_LOST, error="worker lost: its process died")))
        if broken:
            for fut, task in list(self.inflight.items()):  # the rest of the pool went with it
                self.inflight.pop(fut)
                out.append((task, Outcome(WORKER_LOST, error="worker lost: its process died")))
            assert self.pool is not None
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None
        return out

    def close(self) -> None:
        """Stop the workers once their logs are done (none are when the driver closes the engine)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None

    def abort(self) -> None:
        """Stop the workers now (an interrupted run): each drops its log, then is killed after a grace."""
        if self.pool is None:
            return
        procs = list(getattr(self.pool, "_processes", {}).values())  # no public way to stop a pool's workers
        for proc in procs:
            with contextlib.suppress(OSError):
                proc.terminate()
        self.pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + ABORT_GRACE_S
        for proc in procs:
            proc.join(max(deadline - time.monotonic(), 0.0))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        self.pool = None
