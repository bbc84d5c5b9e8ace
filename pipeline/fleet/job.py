"""Labelling one input of a fleet inside a worker, and what a failure means for the driver.

A worker loads the Segmenter once (:class:`Worker`) and then runs the ordinary streaming label job
(``pipeline.label.run_label``) on whole logs with it. An MCAP on an object store is read in place
from one streamed GET, and an output on one is streamed out in a multipart upload that appears only
when the job commits it (``pipeline.object_store``); the other remote inputs (bags, pcaps, scan
files: read by libraries that want a path) are streamed to a temporary folder of the worker's
under the run's parent (``storage.worker_temp_dir``) first. The worker never raises: it returns
an :class:`Outcome` whose ``kind`` tells the driver what to do:

- ``done``;
- ``bad-input``: a ``HarpnextError`` (corrupt, unsupported, no clouds): quarantined after one try;
- ``transient``: ``OSError`` (I/O, network, object-store timeouts), ``TimeoutError``: retried with
  backoff up to ``--retries``; a worker that dies is treated the same way by the engines;
- ``internal``: anything else (a bug): failed, not retried;
- ``worker-lost`` (set by the engines, never by a worker): the worker died with the log in hand;
  retried like a transient failure, and quarantined once it has happened ``--retries`` + 1 times
  (a log that crashes or exhausts every worker it is given must not be retried forever).
"""

from __future__ import annotations

import os
import shutil
import socket
import time
from dataclasses import dataclass, replace
from pathlib import Path

from harpnext.errors import HarpnextError
from pipeline.fleet.kinds import output_rel
from pipeline.fleet.log_input import LogInput
from pipeline.fleet.result import LogResult
from pipeline.fleet.storage import Store, download, is_remote, sweep_run_temps, worker_temp_dir
from pipeline.label import LabelOptions, resolve_weights, run_label
from pipeline.label.network import segmenter_for
from pipeline.object_store import storage_options
from pipeline.sources.remote_source import streams

DONE, BAD_INPUT, TRANSIENT, INTERNAL = "done", "bad-input", "transient", "internal"
WORKER_LOST = "worker-lost"  # the engine lost the worker running the task (killed, crashed, node gone)


@dataclass(frozen=True)
class Task:
    """One input handed to a worker; ``attempt`` counts from 1."""

    log: LogInput
    attempt: int = 1


@dataclass
class Outcome(LogResult):
    """What a worker reports back for one task: its kind (what the driver does next), then its result."""

    kind: str


def classify(exc: BaseException) -> str:
    """``bad-input``, ``transient`` or ``internal`` for an exception raised while labelling one log."""
    if isinstance(exc, HarpnextError):
        return BAD_INPUT
    if isinstance(exc, OSError | TimeoutError | ConnectionError | EOFError):
        return TRANSIENT
    return INTERNAL


def one_line(exc: BaseException) -> str:
    """The exception as one line for the manifest: the message, with its type unless it is our own."""
    text = " ".join((str(exc).strip() or exc.__class__.__name__).split())
    return text if isinstance(exc, HarpnextError) else f"{exc.__class__.__name__}: {text}"


class Worker:
    """One model on one device, reused for every log this worker is given."""

    def __init__(self, template: LabelOptions, out_root: str, fmt: str, name: str = "") -> None:
        weights, _ = resolve_weights(template.weights)
        self.segmenter = segmenter_for(template, weights)
        self.template = replace(template, weights=weights, quiet=True, progress=False, overwrite=True)
        with storage_options(template.storage_options):  # the run's --storage-options, in this worker
            self.store = Store(out_root)
        self.fmt = fmt
        self.name = name or f"{socket.gethostname()}:{os.getpid()}"
        self.device = str(self.segmenter.device)
        self.node = ""  # the Ray node id, set by the Ray actor
        sweep_run_temps(self.store.root)  # what killed workers of this run left on this machine

    def label(self, task: Task) -> Outcome:
        """Label ``task.log``; never raises (see the module docstring for the outcome kinds)."""
        t0 = time.perf_counter()
        temps: list[Path] = []  # the temporary folder, once one is needed
        out_key = output_rel(task.log.rel, self.fmt)
        try:
            with storage_options(self.template.storage_options):
                source, output = self._input(task.log, temps), self._output(out_key)
                opts = replace(self.template, input=source, output=output)
                summary = run_label(opts, segmenter=self.segmenter)
            return Outcome(
                DONE,
                output=self.store.url(out_key),
                scans=summary.scans,
                points=summary.points,
                seconds=time.perf_counter() - t0,
                worker=self.name,
                device=self.device,
                node=self.node,
                class_counts=[int(c) for c in summary.class_counts],
                review=[[s, t, lt] for s, t, lt in summary.review],
            )
        except Exception as exc:  # noqa: BLE001 - every failure becomes an outcome the driver acts on
            return Outcome(
                classify(exc),
                seconds=time.perf_counter() - t0,
                worker=self.name,
                device=self.device,
                node=self.node,
                error=one_line(exc),
            )
        finally:
            for tmp in temps:
                shutil.rmtree(tmp, ignore_errors=True)

    def _output(self, out_key: str) -> Path | str:
        """Where the job writes: a local path (its folder made), or the object's URL (streamed out)."""
        if self.store.remote:
            return self.store.url(out_key)
        local_out = Path(self.store.url(out_key))
        local_out.parent.mkdir(parents=True, exist_ok=True)
        return local_out

    def _input(self, log: LogInput, temps: list[Path]) -> Path | str:
        """What the job reads: a local log, a remote MCAP's URL (read in place), or a local copy."""
        if not is_remote(log.uri):
            return Path(log.uri)
        if not log.files and not log.sidecars and streams(log.uri, self.template.salvage):
            return log.uri
        temps.append(worker_temp_dir(self.store.root))
        return self._fetch(log, temps[-1])

    @staticmethod
    def _fetch(log: LogInput, tmp: Path) -> Path:
        """A streamed local copy of a remote object (with its sidecars) or bag / scan-file folder."""
        name = log.uri.rstrip("/").rsplit("/", 1)[-1]
        if not log.files:
            dest = tmp / "in" / name
            download(log.uri, dest)
            for url in log.sidecars:  # a pcap's metadata JSON, beside it as the pcap reader looks for it
                download(url, dest.parent / url.rsplit("/", 1)[-1])
            return dest
        folder = tmp / "in" / name
        prefix = log.uri.rstrip("/") + "/"
        for url in log.files:
            download(url, folder / url[len(prefix) :])
        return folder
