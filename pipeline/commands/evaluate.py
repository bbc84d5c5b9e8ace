"""``harpnext evaluate PATH``: mIoU, overall accuracy and per-class IoU of weights on labelled data.

PATH is a dataset folder (scored on a whole split) or a log with a ``<topic>/ground_truth`` topic
(labelled on the fly, scored against the truth).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from harpnext.errors import InputError
from pipeline.progress import ProgressBar


def evaluate(
    path: Path = typer.Argument(
        ...,
        help="Dataset folder (manifest.json), a scan-schema .parquet (scored on its label column; "
        "any --split), SemanticKITTI scan files with labels/ beside velodyne/ (file, folder or glob), "
        "or log (MCAP, ROS bag) with a <topic>/ground_truth topic.",
    ),
    weights: Path | None = typer.Option(
        None,
        "--weights",
        "-w",
        help="harpnext safetensors weights [default: the bundled demo weights].",
    ),
    split: str = typer.Option("val", "--split", help="Dataset split to score (all of it)."),
    topic: str | None = typer.Option(
        None,
        "--topic",
        "-t",
        help="Log topic to score (default: every topic with a <topic>/ground_truth).",
    ),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
    precision: str = typer.Option(
        "fp32", "--precision", help="fp32, bf16, fp16 or auto (fp16 on CUDA, bf16 on CPUs with AMX)."
    ),
    batch_size: int = typer.Option(4, "--batch-size", "-b", min=1, help="Scans per network call."),
    workers: int = typer.Option(0, "--workers", min=0, help="Processes reading dataset scans."),
    max_scans: int | None = typer.Option(
        None, "--max-scans", min=1, help="Score only the first N scans of the split."
    ),
    threads: int | None = typer.Option(None, "--threads", min=1, help="torch CPU threads."),
    labels: bool = typer.Option(
        False,
        "--labels",
        help="Score the labels already in a log written by `harpnext label` "
        "(<topic>/labelled vs <topic>/ground_truth); runs no network.",
    ),
    labelled_suffix: str = typer.Option(
        "/labelled", "--labelled-suffix", help="With --labels: suffix of the labelled topics."
    ),
    preset: str = typer.Option(
        "nuscenes", "--preset", help="With --labels: the label set's preset (class names)."
    ),
    truth: Path | None = typer.Option(
        None,
        "--truth",
        help="With --labels: score the label column of PATH (a scan-schema .parquet from `harpnext label`) "
        "against this dataset folder or .parquet (scans paired by header stamp).",
    ),
    as_json: bool = typer.Option(
        False,
        "--json",
        help="Print one JSON object: miou, oacc, iou (class -> IoU or null), fractions 0..1.",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress and no notes on stderr."),
) -> None:
    """Score weights on every scan of a dataset split, or on a simulated drive against its truth;
    prints mIoU, overall accuracy and the per-class IoU table (the paper's Table II form)."""
    import torch

    from harpnext.evaluation.evaluate import evaluate_dataset, evaluate_pairs
    from harpnext.inference.segmenter import Segmenter
    from pipeline.label import resolve_weights
    from pipeline.sources.scan_files import is_glob

    if not path.exists() and not is_glob(str(path)):
        raise InputError(f"{path}: no such dataset folder or log")
    if threads:
        torch.set_num_threads(threads)
    say = (lambda text: None) if quiet else (lambda text: typer.echo(text, err=True))
    if labels and truth is not None:
        _print(_score_parquet_labels(path, truth, max_scans), as_json, None)
        return
    if labels:
        _print(
            _score_labelled_log(path, labelled_suffix, topic, preset, max_scans, quiet),
            as_json,
            None,
        )
        return
    from pipeline.sources.containers import detect_container

    kind = detect_container(path)  # a useless input is refused before the weights load
    is_dataset = kind in ("dataset", "scan-parquet")
    weights_path, is_demo = resolve_weights(weights)
    if is_demo:
        say(
            f"note: no --weights given; using the bundled demo weights ({weights_path.name}), trained on "
            "simulated drives only"
        )
    seg = Segmenter.from_weights(weights_path, device=device, precision=precision)
    if kind == "scan-files":
        from harpnext.evaluation.evaluate import evaluate_pairs
        from pipeline.evaluate.scans import scan_file_pairs

        pairs = scan_file_pairs(path, seg.preset)
        report = evaluate_pairs(seg, _take(pairs, max_scans) if max_scans else pairs, batch_size, str(path))
    elif is_dataset:
        from harpnext.data import ScanDataset

        total = len(ScanDataset(path, split))
        total = min(total, max_scans) if max_scans else total
        with ProgressBar(f"evaluate {split}", total, quiet=quiet) as bar:
            step = (lambda k, n: bar.update(completed=k)) if bar.active else None
            report = evaluate_dataset(seg, path, split, batch_size, workers, max_scans, on_scan=step)
    else:
        from pipeline.evaluate.log import LogPairing, log_pairs

        pairing = LogPairing()
        with ProgressBar("evaluate log", 1.0, quiet=quiet, count=False) as bar:
            prog = (lambda f: bar.update(completed=f or 0.0)) if bar.active else None
            pairs = log_pairs(path, seg.preset.intensity_max, topic, pairing, prog)
            if max_scans:
                pairs = _take(pairs, max_scans)
            report = evaluate_pairs(seg, pairs, batch_size, source=str(path))
        for note in pairing.notes:
            say(note)
        report.extra.update(
            topics=pairing.topics,
            unpaired_scans=pairing.unpaired_scans,
            unpaired_truth=pairing.unpaired_truth,
        )
        if report.scans == 0:
            raise InputError(f"{path}: no scan could be paired with its ground truth (by header stamp)")
    report.extra.update(weights=str(weights_path), weights_sha256=seg.weights_sha256, preset=seg.preset.name)
    _print(report, as_json, weights_path.name)


def _score_labelled_log(path: Path, suffix: str, topic, preset: str, max_scans, quiet: bool):
    from harpnext.data.labelsets import get_labelset
    from harpnext.evaluation.evaluate import evaluate_labels
    from harpnext.presets import get_preset
    from pipeline.evaluate.log import LogPairing, log_label_pairs

    try:
        names = get_labelset(get_preset(preset).labelset).class_names
    except KeyError as exc:
        raise InputError(str(exc.args[0])) from None
    if path.is_dir() and (path / "manifest.json").is_file():
        raise InputError("--labels scores a labelled log; a dataset folder is scored with --weights")
    pairing = LogPairing()
    pairs = log_label_pairs(path, suffix, topic, pairing)
    if max_scans:
        pairs = _take(pairs, max_scans)
    report = evaluate_labels(pairs, names, source=str(path))
    report.extra.update(
        topics=pairing.topics,
        unpaired_scans=pairing.unpaired_scans,
        unpaired_truth=pairing.unpaired_truth,
        labels_from=f"<topic>{suffix}",
        preset=preset,
    )
    if report.scans == 0:
        raise InputError(f"{path}: no labelled scan could be paired with its ground truth (by header stamp)")
    return report


def _score_parquet_labels(path: Path, truth: Path, max_scans):
    from harpnext.data import ScanDataset
    from harpnext.evaluation.evaluate import evaluate_labels
    from pipeline.evaluate.parquet import parquet_label_pairs

    unpaired: list[int] = []
    pairs = parquet_label_pairs(path, truth, unpaired)
    if max_scans:
        pairs = _take(pairs, max_scans)
    names = ScanDataset(path, "all").labelset.class_names
    report = evaluate_labels(pairs, names, source=str(path))
    report.extra.update(truth=str(truth), unpaired_scans=len(unpaired))
    if report.scans == 0:
        raise InputError(f"{path}: no scan could be paired with a scan of {truth} (by header stamp)")
    return report


def _print(report, as_json: bool, weights_name: str | None) -> None:
    from harpnext.evaluation.metrics import format_iou_table

    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
        return
    s = report.scores
    what = f"weights {weights_name}" if weights_name else f"labels of {report.extra.get('labels_from')}"
    typer.echo(
        f"{report.scans} scans, {s.points:,} points scored"
        + (f" ({report.unscored_points:,} non-finite points left out)" if report.unscored_points else "")
        + f"; {report.source}; {what}"
    )
    typer.echo(format_iou_table(s, title="HARP-NeXt"))
    miou = "-" if s.miou is None else f"{100 * s.miou:.1f} %"
    oacc = "-" if s.oacc is None else f"{100 * s.oacc:.1f} %"
    typer.echo(f"mIoU {miou}   oAcc {oacc}   (IoU in %, '-' = class absent from truth and prediction)")


def _take(iterator, n: int):
    for i, item in enumerate(iterator):
        if i >= n:
            return
        yield item


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
