"""``harpnext evaluate PATH``: mIoU, overall accuracy and per-class IoU of weights on labelled data.

PATH is a dataset folder (scored on a whole split) or a log with a ``<topic>/ground_truth`` topic
(labelled on the fly, scored against the truth).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, TypeVar

import typer

from harpnext.errors import InputError
from pipeline.commands.option_group import takes_options
from pipeline.progress import ProgressBar

if TYPE_CHECKING:
    from harpnext.evaluation.evaluate import EvaluationReport
    from harpnext.inference.segmenter import Segmenter
    from pipeline.evaluate.log import LogPairing

T = TypeVar("T")

PathArg = Annotated[
    Path,
    typer.Argument(
        help="Dataset folder (manifest.json), a scan-schema .parquet (scored on its label column; "
        "any --split), SemanticKITTI scan files with labels/ beside velodyne/ (file, folder or glob), "
        "or log (MCAP, ROS bag) with a <topic>/ground_truth topic.",
    ),
]


@dataclass(frozen=True)
class EvaluateFlags:
    """``evaluate``'s options."""

    weights: Annotated[
        Path | None,
        typer.Option(
            "--weights", "-w", help="harpnext safetensors weights [default: the bundled demo weights]."
        ),
    ] = None
    split: Annotated[str, typer.Option("--split", help="Dataset split to score (all of it).")] = "val"
    topic: Annotated[
        str | None,
        typer.Option(
            "--topic", "-t", help="Log topic to score (default: every topic with a <topic>/ground_truth)."
        ),
    ] = None
    device: Annotated[str, typer.Option("--device", help="auto, cpu, cuda or cuda:N.")] = "auto"
    precision: Annotated[
        str,
        typer.Option(
            "--precision",
            help="auto (as label: fp16 on CUDA, bf16 on CPUs with AMX/AVX-512 BF16, else fp32), fp32, "
            "bf16 or fp16. The default is label's, so the score is that of the labels label writes; "
            "the precision used is printed and in --json.",
        ),
    ] = "auto"
    row_fill: Annotated[
        str,
        typer.Option(
            "--row-fill",
            help="auto, on or off: virtual points in a sparse sensor's empty range-image rows, as label "
            "adds them (the default is label's).",
        ),
    ] = "auto"
    batch_size: Annotated[int, typer.Option("--batch-size", "-b", min=1, help="Scans per network call.")] = 4
    workers: Annotated[int, typer.Option("--workers", min=0, help="Processes reading dataset scans.")] = 0
    max_scans: Annotated[
        int | None, typer.Option("--max-scans", min=1, help="Score only the first N scans of the split.")
    ] = None
    threads: Annotated[int | None, typer.Option("--threads", min=1, help="torch CPU threads.")] = None
    labels: Annotated[
        bool,
        typer.Option(
            "--labels",
            help="Score the labels already in a log written by `harpnext label` "
            "(<topic>/labelled vs <topic>/ground_truth); runs no network.",
        ),
    ] = False
    labelled_suffix: Annotated[
        str, typer.Option("--labelled-suffix", help="With --labels: suffix of the labelled topics.")
    ] = "/labelled"
    preset: Annotated[
        str, typer.Option("--preset", help="With --labels: the label set's preset (class names).")
    ] = "nuscenes"
    truth: Annotated[
        Path | None,
        typer.Option(
            "--truth",
            help="With --labels: score the label column of PATH (a scan-schema .parquet from "
            "`harpnext label`) against this dataset folder or .parquet (scans paired by header stamp).",
        ),
    ] = None
    as_json: Annotated[
        bool,
        typer.Option(
            "--json", help="Print one JSON object: miou, oacc, iou (class -> IoU or null), fractions 0..1."
        ),
    ] = False
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress and no notes on stderr.")] = False

    def say(self, text: str) -> None:
        """A note on stderr, unless ``--quiet``."""
        if not self.quiet:
            typer.echo(text, err=True)


@takes_options()
def evaluate(path: PathArg, flags: EvaluateFlags) -> None:
    """Score weights on every scan of a dataset split, or on a simulated drive against its truth;
    prints mIoU, overall accuracy and the per-class IoU table (the paper's Table II form)."""
    import torch

    from pipeline.sources.scan_files import is_glob

    if not path.exists() and not is_glob(str(path)):
        raise InputError(f"{path}: no such dataset folder or log")
    if flags.threads:
        torch.set_num_threads(flags.threads)
    if flags.labels and flags.truth is not None:
        _print(_score_parquet_labels(path, flags.truth, flags.max_scans), flags.as_json, None)
    elif flags.labels:
        _print(_score_labelled_log(path, flags), flags.as_json, None)
    else:
        report, weights_name = _score_network(path, flags)
        _print(report, flags.as_json, weights_name)


def _segmenter(flags: EvaluateFlags) -> tuple[Segmenter, Path]:
    """The network of ``--weights`` (or of the demo weights, with a note) and its weights file."""
    from harpnext.inference.segmenter import Segmenter
    from pipeline.label import resolve_weights

    weights_path, is_demo = resolve_weights(flags.weights)
    if is_demo:
        flags.say(
            f"note: no --weights given; using the bundled demo weights ({weights_path.name}), trained on "
            "simulated drives only"
        )
    seg = Segmenter.from_weights(
        weights_path, device=flags.device, precision=flags.precision, row_fill=flags.row_fill
    )
    return seg, weights_path


def _score_network(path: Path, flags: EvaluateFlags) -> tuple[EvaluationReport, str]:
    """Label PATH's scans with the network and score them; the report and the weights file's name."""
    from pipeline.sources.containers import detect_container

    kind = detect_container(path)  # a useless input is refused before the weights load
    seg, weights_path = _segmenter(flags)
    if kind == "scan-files":
        from harpnext.evaluation.evaluate import evaluate_pairs
        from pipeline.evaluate.scans import scan_file_pairs

        pairs = _take(scan_file_pairs(path, seg.preset), flags.max_scans)
        report = evaluate_pairs(seg, pairs, flags.batch_size, str(path))
    elif kind in ("dataset", "scan-parquet"):
        report = _score_dataset(path, seg, flags)
    else:
        report = _score_log(path, seg, flags)
    report.extra.update(
        weights=str(weights_path),
        weights_sha256=seg.weights_sha256,
        preset=seg.preset.name,
        precision=seg.precision,
        row_fill=seg.row_fill,
    )
    return report, weights_path.name


def _score_dataset(path: Path, seg: Segmenter, flags: EvaluateFlags) -> EvaluationReport:
    from harpnext.data import ScanDataset
    from harpnext.evaluation.evaluate import evaluate_dataset

    total = len(ScanDataset(path, flags.split))
    total = min(total, flags.max_scans) if flags.max_scans else total
    with ProgressBar(f"evaluate {flags.split}", total, quiet=flags.quiet) as bar:
        step = (lambda k, n: bar.update(completed=k)) if bar.active else None
        return evaluate_dataset(
            seg, path, flags.split, flags.batch_size, flags.workers, flags.max_scans, on_scan=step
        )


def _score_log(path: Path, seg: Segmenter, flags: EvaluateFlags) -> EvaluationReport:
    from harpnext.evaluation.evaluate import evaluate_pairs
    from pipeline.evaluate.log import LogPairing, log_pairs

    pairing = LogPairing()
    with ProgressBar("evaluate log", 1.0, quiet=flags.quiet, count=False) as bar:
        prog = (lambda f: bar.update(completed=f or 0.0)) if bar.active else None
        pairs = log_pairs(path, seg.preset.intensity_max, flags.topic, pairing, prog)
        report = evaluate_pairs(seg, _take(pairs, flags.max_scans), flags.batch_size, source=str(path))
    for note in pairing.notes:
        flags.say(note)
    report.extra.update(_pairing_facts(pairing))
    if report.scans == 0:
        raise InputError(f"{path}: no scan could be paired with its ground truth (by header stamp)")
    return report


def _score_labelled_log(path: Path, flags: EvaluateFlags) -> EvaluationReport:
    from harpnext.data.labelsets import get_labelset
    from harpnext.evaluation.evaluate import evaluate_labels
    from harpnext.presets import get_preset
    from pipeline.evaluate.log import LogPairing, log_label_pairs

    try:
        names = get_labelset(get_preset(flags.preset).labelset).class_names
    except KeyError as exc:
        raise InputError(str(exc.args[0])) from None
    if path.is_dir() and (path / "manifest.json").is_file():
        raise InputError("--labels scores a labelled log; a dataset folder is scored with --weights")
    pairing = LogPairing()
    pairs = log_label_pairs(path, flags.labelled_suffix, flags.topic, pairing)
    report = evaluate_labels(_take(pairs, flags.max_scans), names, source=str(path))
    report.extra.update(
        _pairing_facts(pairing), labels_from=f"<topic>{flags.labelled_suffix}", preset=flags.preset
    )
    if report.scans == 0:
        raise InputError(f"{path}: no labelled scan could be paired with its ground truth (by header stamp)")
    return report


def _score_parquet_labels(path: Path, truth: Path, max_scans: int | None) -> EvaluationReport:
    from harpnext.data import ScanDataset
    from harpnext.evaluation.evaluate import evaluate_labels
    from pipeline.evaluate.parquet import parquet_label_pairs

    unpaired: list[int] = []
    pairs = _take(parquet_label_pairs(path, truth, unpaired), max_scans)
    names = ScanDataset(path, "all").labelset.class_names
    report = evaluate_labels(pairs, names, source=str(path))
    report.extra.update(truth=str(truth), unpaired_scans=len(unpaired))
    if report.scans == 0:
        raise InputError(f"{path}: no scan could be paired with a scan of {truth} (by header stamp)")
    return report


def _pairing_facts(pairing: LogPairing) -> dict[str, object]:
    """What pairing a log's scans with their truth found, for the report's ``extra``."""
    return {
        "topics": pairing.topics,
        "unpaired_scans": pairing.unpaired_scans,
        "unpaired_truth": pairing.unpaired_truth,
    }


def _print(report: EvaluationReport, as_json: bool, weights_name: str | None) -> None:
    from harpnext.evaluation.metrics import format_iou_table

    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
        return
    s = report.scores
    what = (
        f"weights {weights_name} in {report.extra.get('precision')}"
        if weights_name
        else f"labels of {report.extra.get('labels_from')}"
    )
    typer.echo(f"{report.scans} scans, {_points_line(report)}; {report.source}; {what}")
    typer.echo(format_iou_table(s, title="HARP-NeXt"))
    miou = "-" if s.miou is None else f"{100 * s.miou:.1f} %"
    oacc = "-" if s.oacc is None else f"{100 * s.oacc:.1f} %"
    typer.echo(f"mIoU {miou}   oAcc {oacc}   (IoU in %, '-' = class absent from truth and prediction)")


def _points_line(report: EvaluationReport) -> str:
    """Which points the scores count: those with a truth class that the network predicted, of all."""
    parts = [f"{report.scores.points:,} of {report.total_points:,} points scored (those with a truth class)"]
    if report.no_truth_points:
        parts.append(f"{report.no_truth_points:,} without one (ignored)")
    if report.unscored_points:
        parts.append(f"{report.unscored_points:,} with one left out (non-finite or zero range)")
    return ", ".join(parts)


def _take(items: Iterable[T], n: int | None) -> Iterator[T]:
    """The first ``n`` of ``items`` (all of them when ``n`` is None or 0)."""
    for i, item in enumerate(items):
        if n and i >= n:
            return
        yield item


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
