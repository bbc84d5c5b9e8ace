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
from pipeline.fleet.manifest import Manifest, Record, settings_hash
from pipeline.fleet.options import FleetOptions
from pipeline.fleet.progress import FleetProgress
from pipeline.fleet.report import ReportBuilder, RowFile, write_report
from pipeline.fleet.resume import ResumeKey, ResumeRules, output_settings, plan
from pipeline.fleet.storage import Store, abort_stale_uploads, clean_stale_temps, sweep_run_temps
from pipeline.label import LabelOptions, resolve_weights
from pipeline.object_store import storage_options

__all__ = ["FleetOptions", "FleetProgress", "FleetResult", "output_settings", "run_fleet"]


@dataclass
class FleetResult:
    """What a fleet run ended with: its counts, the inputs not done, where the manifest and report are.

    No record per input is held: the report (``report.json``) lists every input.
    """

    total: int  # inputs of the sources with a record (every one, after a run that was not interrupted)
    skipped: int  # logs already done by an earlier run
    wall_s: float
    engine: str
    workers: int
    manifest: str
    report: str
    labelled: int = 0  # logs labelled (done) by this run: the report's ``labelled_this_run``
    scans: int = 0  # scans of the done inputs (this run's and the earlier ones')
    not_done: list[Record] = dataclasses.field(default_factory=list)  # failed or quarantined, by input
    not_logs: Discovery | None = None  # the files found under the sources that are not logs


def run_fleet(
    opts: FleetOptions,
    template: LabelOptions,
    *,
    on_progress: Callable[[FleetProgress], None] | None = None,
) -> FleetResult:
    """Label every log of ``opts.sources`` into ``opts.output``; returns the run's counts.

    What is held per log: the queue of logs to label, the names of the sources' logs (the report
    covers those) and their output keys while listing (two logs must not share one), and the status
    of each earlier record (to skip the done ones) while planning. Records are streamed.
    ``template.storage_options`` reach every object store the driver and the workers open.
    """
    with storage_options(template.storage_options):
        return _run_fleet(opts, template, on_progress)


def _run_fleet(
    opts: FleetOptions, template: LabelOptions, on_progress: Callable[[FleetProgress], None] | None
) -> FleetResult:
    """:func:`run_fleet` within the run's storage options."""
    t0 = time.perf_counter()
    store = Store(opts.output)
    local_out = _local_output(store, opts.output)
    found = discover_all(opts.sources, fmt=opts.fmt, skip=local_out)
    template, weights = _prepare(template, opts, local_out)
    abort_stale_uploads(store)  # what killed writers left open under an S3 OUT (never visible)
    sweep_run_temps(opts.output)  # the temporary folders killed workers of an earlier run left here
    key = _resume_key(template, weights, opts.fmt)
    manifest = Manifest(store)
    rules = ResumeRules(key, opts.fmt, force=opts.force, retry_failed=opts.retry_failed)
    rels = frozenset(log.rel for log in found.logs)
    work = plan(found.logs, manifest.index(), rules, store)
    found = dataclasses.replace(found, logs=[])  # the queue holds the logs to label, nothing else does
    ledger = Ledger(manifest, key, FleetProgress.after_plan(len(rels), work.kept), on_progress)
    workers = worker_count(opts.workers, template.device, len(work.todo))
    ledger.tell()
    tried = len(work.todo)
    try:
        engine_start_s = _label(work.todo, opts, template, workers, ledger, local_out)
    except KeyboardInterrupt:
        raise interrupted(ledger.progress, store, local_out) from None
    finally:
        sweep_run_temps(opts.output)  # the workers are gone: their temporary folders and the parent

    def facts() -> dict[str, Any]:
        run = _run_facts(
            opts, template, weights, key, workers, tried, ledger.progress,
            engine_start_s=engine_start_s, wall_s=time.perf_counter() - t0,
        )  # fmt: skip
        return {**run, "not_logs": {"count": found.skipped_count, "first": [vars(s) for s in found.skipped]}}

    report = _compact_and_report(manifest, store, opts.review_scans, _class_names(weights), rels, facts)
    wall = time.perf_counter() - t0
    return FleetResult(
        total=report.inputs,
        skipped=ledger.progress.skipped,
        wall_s=wall,
        engine=opts.engine,
        workers=workers,
        manifest=store.url(MANIFEST),
        report=store.url(REPORT),
        labelled=ledger.progress.done,
        scans=report.scans,
        not_done=report.not_done,
        not_logs=found,
    )


def _compact_and_report(
    manifest: Manifest,
    store: Store,
    review_scans: int,
    class_names: tuple[str, ...],
    rels: frozenset[str],
    facts: Callable[[], dict[str, Any]],
) -> ReportBuilder:
    """Compact the manifest and write ``report.json`` (of the inputs ``rels``) on the same pass.

    The report's per-input rows wait in a temporary file until its other sections are known.
    """
    rows = RowFile()
    try:
        report = ReportBuilder(class_names, review_scans, rows.add, rels)
        manifest.compact(report.add)
        write_report(store, report.sections(facts()), rows.rows())
    finally:
        rows.close()
    return report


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
