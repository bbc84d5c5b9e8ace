"""The annotation loop end to end, on a sensor the bundled weights never saw (the simulator's VLP-16).

    python benchmarks/loop.py [--pool 30] [--heldout 20] [--k 6] [--seed 0] [--epochs N]
                              [--rank score,entropy,balanced] [--no-spread] [--precision auto]
                              [--row-fill auto] [--train-args '...']
                              [--work DIR] [--json OUT]

1. simulates a VLP-16 drive of ``--pool`` scans (the team's log) and another of ``--heldout`` scans
   (the held-out drive, with its ground truth as a dataset);
2. labels the pool drive with the demo weights (``harpnext label --uncertainty``);
3. exports ``--k`` scans by each ranking of ``--rank`` (``harpnext export scans --review K --rank R``:
   score, entropy, balanced; the default is the export's default ranking alone; spread over the
   drive as the export spreads them, at most one scan from each of ``--k`` stretches, unless
   ``--no-spread``) and ``--k`` scans drawn at random (seeded);
4. writes the simulator's truth into the exported PCD files' ``label`` field, as an annotator would;
5. converts both (``harpnext convert annotations``) and fine-tunes the demo weights on each
   (``harpnext train --init demo --finetune``, each in its own process: minutes and peak RSS are
   its own);
6. scores the demo weights and both fine-tuned ones on the held-out drive.

``--precision`` (default ``auto``) is the precision of every step: labelling, fine-tuning and
scoring; ``auto`` resolves per step and CPU (``harpnext.inference.precision``: bf16 only on a CPU
with bf16 matrix units, where it is native; fp32 elsewhere, where bf16 is emulated and many times
slower; the trainer's ``auto`` is fp32 on every CPU).

Prints a table: before, after (each ranking), after (random), minutes (wall), CPU seconds (user +
system) and peak RSS of each fine-tune, headed by the precisions ``--precision`` resolved to. On a
shared machine the wall time grows with the other load; CPU s / 2 is the time on two idle cores.
``--row-fill`` (default ``auto``, as every command's) is the row fill of labelling, fine-tuning and
scoring (``harpnext.model.row_fill``: virtual points in the rows the VLP-16 leaves empty on the
demo weights' 32-row image); ``off`` gives the loop on the points as they are.
``--epochs`` shortens the fine-tunes (the recipe's schedule otherwise), for a quick run on a busy
machine; a run with it is not the recipe's figure.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HARPNEXT = [sys.executable, "-m", "pipeline"]
SENSOR = "vlp16"


def sh(*args: str) -> None:
    """Run a harpnext command; stop with its error output when it fails."""
    res = subprocess.run([*HARPNEXT, *args], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"harpnext {' '.join(args)} failed:\n{res.stderr.strip()[-3000:]}")


def measured(*args: str) -> tuple[float, float, float]:
    """Run a harpnext command in its own process: (minutes, CPU seconds, peak RSS GiB of that process).

    CPU seconds (user + system) are the process's own: on a shared machine they stay near what the
    run costs alone, where the wall time grows with the other load."""
    started = time.monotonic()
    proc = subprocess.Popen([*HARPNEXT, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"harpnext {' '.join(args)} failed:\n{err.strip()[-3000:]}")
    return (time.monotonic() - started) / 60, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 2**20


def simulate(
    work: Path, pool: int, heldout: int, seed: int, precision: str, row_fill: str = "auto"
) -> tuple[Path, Path]:
    """The pool drive's labelled log and the held-out drive's dataset."""
    pool_log = str(work / "pool.mcap")
    sh("synth", "-n", str(pool), "--sensor", SENSOR, "--seed", str(seed), "-o", pool_log, "-q", "--overwrite")
    held = work / "heldout"
    held_log = str(work / "heldout.mcap")
    sh("synth", "-n", str(heldout), "--sensor", SENSOR, "--seed", str(seed + 1000), "-o", held_log, "-q",
       "--dataset", str(held), "--split", "val", "--overwrite")  # fmt: skip
    sh("label", str(work / "pool.mcap"), "-o", str(work / "pool_labelled.mcap"), "--uncertainty",
       "--precision", precision, "--row-fill", row_fill, "--overwrite", "-q")  # fmt: skip
    return work / "pool_labelled.mcap", held


def annotate(folder: Path, truth: dict[int, np.ndarray]) -> None:
    """Write the simulator's truth into every exported PCD's label field (binary PCD, as tools do)."""
    from pypcd4 import Encoding, PointCloud

    index = json.loads((folder / "review.json").read_text())
    for scan in index["scans"]:
        path = folder / f"{scan['name']}.pcd"
        if not path.exists():
            continue
        data = PointCloud.from_path(path).pc_data.copy()
        data["label"] = truth[int(scan["log_time_ns"])]
        names = data.dtype.names or ()
        cloud = PointCloud.from_points([data[n] for n in names], names, [data.dtype[n] for n in names])
        cloud.save(path, encoding=Encoding.BINARY)


def exports(
    labelled: Path, work: Path, k: int, seed: int, rankings: list[str], spread: bool
) -> dict[str, Path]:
    """K scans by each ranking (``spread``: one a stretch of the drive) and K at random, each in its
    own folder."""
    from pipeline.review.annotator_export import export_scans

    out = {}
    for ranking in rankings:
        name = f"{ranking}_spread" if spread else ranking
        out[name] = work / f"rank_{name}"
        shutil.rmtree(out[name], ignore_errors=True)
        export_scans(labelled, out[name], fmt="pcd", review=k, overwrite=True, ranking=ranking, spread=spread)
    every = work / "every"
    export_scans(labelled, every, fmt="pcd", overwrite=True)
    chance = work / "random"
    shutil.rmtree(chance, ignore_errors=True)
    chance.mkdir()
    shutil.copy(every / "review.json", chance / "review.json")
    for p in random.Random(seed).sample(sorted(every.glob("*.pcd")), k):
        shutil.copy(p, chance / p.name)
    return out | {"random": chance}


def truth_of(labelled: Path) -> dict[int, np.ndarray]:
    """The simulator's labels of every scan of the labelled log, by log time."""
    from pipeline.review.labelled_log import iter_frames, open_labelled

    out = {}
    for f in iter_frames(open_labelled(labelled), truth=True):
        if f.truth is None:
            raise SystemExit(f"{labelled}: scan at {f.log_time_ns} has no ground truth")
        out[f.log_time_ns] = f.truth
    return out


def score(weights: str, heldout: Path, precision: str, row_fill: str = "auto") -> float:
    """mIoU (%) of ``weights`` on the held-out drive."""
    from harpnext import Segmenter
    from harpnext.evaluation.evaluate import evaluate_dataset

    seg = Segmenter.from_weights(weights, device="cpu", precision=precision, row_fill=row_fill)
    miou = evaluate_dataset(seg, heldout, split="val").scores.miou
    return 100 * float(miou or 0.0)


def finetune(
    work: Path, name: str, folder: Path, epochs: int | None, precision: str, train_args: list[str]
) -> tuple[Path, float, float, float]:
    """Convert one folder of annotations and fine-tune on it: (best weights, minutes, CPU seconds,
    peak RSS GiB). ``train_args``: more ``harpnext train`` options (they replace the recipe's)."""
    from pipeline.convert.annotations import convert_annotations

    ds, run = work / f"ds_{name}", work / f"run_{name}"
    shutil.rmtree(ds, ignore_errors=True)
    shutil.rmtree(run, ignore_errors=True)
    convert_annotations(folder, ds)
    from harpnext.inference.weights_file import demo_weights

    extra = ["--epochs", str(epochs)] if epochs else []
    init = str(demo_weights())
    args = ["--init", init, "--finetune", "--precision", precision, "-o", str(run), "-q", *extra, *train_args]
    minutes, cpu, rss = measured("train", str(ds), *args)
    return run / "best.safetensors", minutes, cpu, rss


def resolved_precisions(precision: str) -> str:
    """What ``precision`` resolves to on this CPU for labelling and scoring, and for fine-tuning."""
    import torch

    from harpnext.inference.precision import resolve_precision
    from harpnext.train.loop import autocast_dtype

    inference = resolve_precision(precision, torch.device("cpu"))
    dtype = autocast_dtype(precision, torch.device("cpu"))
    training = {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]
    return f"labelling and scoring {inference}, fine-tuning {training}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pool", type=int, default=30)
    ap.add_argument("--heldout", type=int, default=20)
    ap.add_argument("--k", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=None, help="shorter fine-tunes than the recipe's")
    ap.add_argument(
        "--precision", default="auto", help="precision of labelling, fine-tuning and scoring (auto: per CPU)"
    )
    ap.add_argument(
        "--rank", default=None, help="rankings to compare, comma-separated (default: the export's)"
    )
    ap.add_argument("--row-fill", default="auto", help="row fill of labelling, fine-tuning and scoring")
    ap.add_argument(
        "--spread",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="rankings pick one scan a stretch of the drive (export's default); --no-spread: anywhere",
    )
    ap.add_argument(
        "--train-args",
        default="",
        help="more `harpnext train` options for every fine-tune, e.g. '--crop 160'",
    )
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    work = a.work or Path(f"/tmp/harpnext-loop-{a.seed}")
    work.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    labelled, heldout = simulate(work, a.pool, a.heldout, a.seed, a.precision, a.row_fill)
    from pipeline.review.ranking import DEFAULT_RANKING

    rankings = a.rank.split(",") if a.rank else [DEFAULT_RANKING]
    folders = exports(labelled, work, a.k, a.seed, rankings, a.spread)
    truth = truth_of(labelled)
    rows: dict[str, dict[str, Any]] = {"before": {"miou": score("demo", heldout, a.precision, a.row_fill)}}
    train_args = ["--row-fill", a.row_fill, *shlex.split(a.train_args)]
    done: dict[frozenset[str], str] = {}
    for name, folder in folders.items():
        picked = frozenset(p.name for p in folder.glob("*.pcd"))
        if picked in done:  # the same scans as an earlier row: the same fine-tune (seeded), not rerun
            rows[name] = rows[done[picked]] | {"same_as": done[picked]}
            continue
        done[picked] = name
        annotate(folder, truth)
        weights, minutes, cpu, rss = finetune(work, name, folder, a.epochs, a.precision, train_args)
        rows[name] = {
            "miou": score(str(weights), heldout, a.precision, a.row_fill),
            "minutes": minutes,
            "cpu_s": cpu,
            "peak_rss_gib": rss,
            "scans": sorted(picked),
        }
    print_table(rows, a)
    print(f"whole benchmark: {(time.monotonic() - started) / 60:.1f} min; files in {work}")
    if a.json:
        a.json.write_text(
            json.dumps({"settings": vars(a) | {"work": str(work)}, "rows": rows}, indent=2, default=str)
        )


def print_table(rows: dict[str, dict[str, Any]], a: argparse.Namespace) -> None:
    """The table: mIoU on the held-out drive before and after each fine-tune, its minutes (wall), CPU
    seconds and memory; CPU s / 2 is the wall time on two otherwise idle cores."""
    print(
        f"VLP-16 (simulated): {a.k} corrected scans of a {a.pool}-scan drive, held-out drive of {a.heldout}"
    )
    print(f"precision (--precision {a.precision}): {resolved_precisions(a.precision)}; row fill {a.row_fill}")
    extra = f" --epochs {a.epochs}" if a.epochs else ""
    print(f"fine-tunes: harpnext train --init demo --finetune{extra} {a.train_args}".rstrip())
    print(f"{'weights':<22} {'mIoU %':>7} {'gain':>6} {'minutes':>8} {'CPU s':>7} {'peak RSS GiB':>13}")
    base = rows["before"]["miou"]
    for name, r in rows.items():
        label = "demo (before)" if name == "before" else f"after ({name})"
        minutes = f"{r['minutes']:.1f}" if "minutes" in r else "-"
        rss = f"{r['peak_rss_gib']:.2f}" if "peak_rss_gib" in r else "-"
        cpu = f"{r['cpu_s']:.0f}" if "cpu_s" in r else "-"
        same = f"  (the scans of {r['same_as']})" if "same_as" in r else ""
        gain = r["miou"] - base
        print(f"{label:<22} {r['miou']:>7.1f} {gain:>+6.1f} {minutes:>8} {cpu:>7} {rss:>13}{same}")


if __name__ == "__main__":
    main()
