"""The fleet driver: discover the logs, skip the done ones, hand the rest to an engine, record, report.

The driver is the same for both engines; an engine only runs tasks (``submit``) and returns
outcomes as they end (``wait``). Logs go out largest first, one per free worker (``schedule``).
Bad input is quarantined after one try; transient failures (I/O, object-store errors, a lost
worker) go back in the queue after a backoff until ``retries`` more tries are spent (``policy``).
Every ended input gets its manifest record at once (``ledger``), so a run killed at any moment
loses only the logs in flight, which the next run labels again (outputs are atomic, so each
appears exactly once). Which logs a run skips is ``resume``; the run loop is ``loop``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harpnext.errors import InputError
from pipeline.fleet.discover import Discovery, LogInput, discover_all
from pipeline.fleet.engines import make_engine, worker_count
from pipeline.fleet.interrupt import interrupted
from pipeline.fleet.layout import MANIFEST, REPORT
from pipeline.fleet.ledger import Ledger
from pipeline.fleet.loop import label_all
from pipeline.fleet.manifest import DONE, Manifest, Record, settings_hash
from pipeline.fleet.options import FleetOptions
from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.report import build_report, write_report
from pipeline.fleet.resume import ResumeKey, ResumeRules, output_settings, plan
from pipeline.fleet.storage import Store, abort_stale_uploads, clean_stale_temps
from pipeline.label import LabelOptions, resolve_weights

__all__ = ["FleetOptions", "FleetProgress", "FleetResult", "output_settings", "run_fleet"]


@dataclass
class FleetResult:
    """What a fleet run ended with: every input's record, and where the manifest and report are."""

    records: list[Record]
    skipped: int  # logs already done by an earlier run
    wall_s: float
    engine: str
    workers: int
    manifest: str
    report: str
    labelled: int = 0  # logs labelled (done) by this run: the report's ``labelled_this_run``
    not_logs: Discovery | None = None  # the files found under the sources that are not logs

    @property
    def not_done(self) -> list[Record]:
        return [r for r in self.records if r.status != DONE]

    @property
    def scans(self) -> int:
        return sum(r.scans for r in self.records if r.status == DONE)


def run_fleet(
    opts: FleetOptions,
    template: LabelOptions,
    *,
    on_progress: Callable[[FleetProgress], None] | None = None,
) -> FleetResult:
    """Label every log of ``opts.sources`` into ``opts.output``; returns the records of every input."""
    t0 = time.perf_counter()
    store = Store(opts.output)
    local_out = _local_output(store, opts.output)
    found = discover_all(opts.sources, fmt=opts.fmt, skip=local_out)
    logs = found.logs
    template, weights = _prepare(template, opts, local_out)
    abort_stale_uploads(store)  # what killed writers left open under an S3 OUT (never visible)
    key = _resume_key(template, weights, opts.fmt)
    manifest = Manifest(store)
    rules = ResumeRules(key, opts.fmt, force=opts.force, retry_failed=opts.retry_failed)
    kept, todo = plan(logs, manifest.load(), rules, store)
    ledger = Ledger(manifest, key, kept, FleetProgress.after_plan(len(logs), kept.values()), on_progress)
    workers = worker_count(opts.workers, template.device, len(todo))
    ledger.tell()
    try:
        engine_start_s = _label(todo, opts, template, workers, ledger, local_out)
    except KeyboardInterrupt:
        raise interrupted(ledger.progress, store, local_out) from None
    records = ledger.in_order(logs)
    manifest.compact()
    class_names = _class_names(weights)
    wall = time.perf_counter() - t0
    run = _run_facts(
        opts,
        template,
        weights,
        key,
        workers,
        len(todo),
        ledger.progress,
        engine_start_s=engine_start_s,
        wall_s=wall,
    )
    run["not_logs"] = {"count": found.skipped_count, "first": [vars(s) for s in found.skipped]}
    report = build_report(records, class_names=class_names, run=run, review_scans=opts.review_scans)
    write_report(store, report)
    return FleetResult(
        records,
        ledger.progress.skipped,
        wall,
        opts.engine,
        workers,
        store.url(MANIFEST),
        store.url(REPORT),
        labelled=ledger.progress.done,
        not_logs=found,
    )


def _local_output(store: Store, output: str) -> Path | None:
    """The output folder when it is local (None for an object store); refused when it is a file."""
    local_out = None if store.remote else Path(output)
    if local_out is not None and local_out.exists() and not local_out.is_dir():
        raise InputError(f"{local_out}: the output must be a folder")
    return local_out


def _prepare(template: LabelOptions, opts: FleetOptions, local_out: Path | None) -> tuple[LabelOptions, Path]:
    """(the workers' template, the weights): the weights checked before any folder or worker exists.

    A local output folder is made, and cleared of what a killed run was writing (its log is labelled
    again by this run).
    """
    from harpnext.inference.weights_file import read_metadata

    weights, _ = resolve_weights(template.weights)
    read_metadata(weights)  # a bad weights file fails here: before the output folder or any worker exists
    if local_out is not None:
        local_out.mkdir(parents=True, exist_ok=True)
        clean_stale_temps(local_out)
    return dataclasses.replace(template, weights=weights, review_scans=opts.review_scans), weights


def _resume_key(template: LabelOptions, weights: Path, fmt: str) -> ResumeKey:
    """The weights' sha256 and the hash of the settings that change an output's bytes."""
    from harpnext.inference.weights_file import file_sha256

    return ResumeKey(file_sha256(weights), settings_hash(output_settings(template, fmt)))


def _label(
    todo: list[LogInput],
    opts: FleetOptions,
    template: LabelOptions,
    workers: int,
    ledger: Ledger,
    local_out: Path | None,
) -> float:
    """Label ``todo`` on a new engine; returns the seconds it took to start (Ray: init, actors, models)."""
    if not todo:
        return 0.0
    t_engine = time.perf_counter()
    engine = make_engine(opts, template, workers)
    engine_start_s = time.perf_counter() - t_engine
    label_all(engine, todo, ledger, opts, local_out)
    return engine_start_s


def _run_facts(
    opts: FleetOptions,
    template: LabelOptions,
    weights: Path,
    key: ResumeKey,
    workers: int,
    tried: int,
    progress: FleetProgress,
    *,
    engine_start_s: float,
    wall_s: float,
) -> dict[str, Any]:
    """The report's ``run`` section: how the run was asked for, what it labelled, how fast."""
    return {
        "engine": opts.engine,
        "workers": workers,
        "sources": [str(s) for s in opts.sources],
        "output": opts.output,
        "format": opts.fmt,
        "weights": str(weights),
        "weights_sha256": key.weights_sha256,
        "settings_hash": key.settings_hash,
        "settings": output_settings(template, opts.fmt),
        "labelled_this_run": progress.done,  # done by this run (the summary's "labelled")
        "tried_this_run": tried,  # the logs this run handed to workers (done, failed or quarantined)
        "retried": progress.retried,
        "skipped_done": progress.skipped,
        "engine_start_s": engine_start_s,
        "wall_s": wall_s,
        "label_s": progress.label_s,
        # worker-seconds not spent labelling (start-up, scheduling, records), per log tried
        "overhead_per_log_s": (wall_s * workers - progress.label_s) / tried if tried else 0.0,
        "scans_per_s": progress.scans / wall_s if wall_s > 0 else 0.0,
    }


def _class_names(weights: Path) -> tuple[str, ...]:
    """The class names of the weights' label set, by class id."""
    from harpnext.data.labelsets import get_labelset
    from harpnext.inference.weights_file import read_metadata
    from harpnext.presets import get_preset

    return tuple(get_labelset(get_preset(read_metadata(weights)["preset"]).labelset).class_names)
