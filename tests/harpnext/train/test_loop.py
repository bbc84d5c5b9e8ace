"""End-to-end training: a short deterministic run learns, resume is bit-for-bit, the CLI works."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from harpnext.data import ScanDataset
from harpnext.evaluation.evaluate import ScoreAccumulator
from harpnext.inference.weights_file import load_weights
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import preprocess
from harpnext.train.loop import TrainConfig, train
from harpnext.train.schedule import WarmupCosine
from pipeline.cli import main
from tests.helpers.training import TINY_PRESET, write_street_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.set_num_threads(2)
    return write_street_dataset(tmp_path_factory.mktemp("tiny") / "ds", train=4, val=2, seed=0)


def _miou_of(weights: Path, root: Path, split: str):
    state, _ = load_weights(weights)
    model = HARPNeXt(TINY_PRESET)
    model.load_state_dict(state)
    model.eval()
    ds = ScanDataset(root, split)
    acc = ScoreAccumulator(16, ds.labelset.class_names)
    truth_all = []
    with torch.no_grad():
        for i in range(len(ds)):
            pts, lab = ds[i]
            batch = preprocess(torch.from_numpy(pts), [len(pts)], TINY_PRESET)
            pred = model(batch, with_aux=False)["logits"].argmax(1).numpy().astype(np.uint8)
            acc.add(lab, pred)
            truth_all.append(lab)
    return acc.meter.scores(ds.labelset.class_names), np.concatenate(truth_all)


def _chance_miou(truth: np.ndarray, num_classes: int = 16) -> float:
    """The better of two chance-level predictors: always the majority class, or uniform random."""
    truth = truth[truth != 255].astype(np.int64)
    present = np.unique(truth)
    counts = np.bincount(truth, minlength=num_classes)
    majority = counts.max() / len(truth) / len(present)  # IoU of the majority class = its share
    # uniform random over C classes: E[TP_c] = n_c / C, E[FP_c] = (N - n_c) / C, E[FN_c] = n_c (C - 1) / C
    n, c = len(truth), num_classes
    iou_random = [(counts[k] / c) / (counts[k] + (n - counts[k]) / c) for k in range(c)]
    uniform = float(np.mean(iou_random))  # every class is predicted, so all C count
    return max(majority, uniform)


def test_short_run_learns(tiny, tmp_path):
    cfg = TrainConfig(
        dataset=str(tiny),
        output=str(tmp_path / "run"),
        preset=TINY_PRESET,
        epochs=10,
        batch_size=2,
        workers=0,
        lr=2e-3,
        warmup_epochs=1,
        seed=0,
        no_augment=True,
        bn_momentum=0.1,
        val_split=None,
        quiet=True,
    )
    result = train(cfg)
    losses = [h["loss"]["total"] for h in result.history]
    assert len(losses) == 10 and result.steps == 20
    assert losses[-1] < 0.7 * losses[0]
    assert np.mean(losses[-3:]) < np.mean(losses[:3])
    scores, truth = _miou_of(tmp_path / "run" / "last.safetensors", tiny, "train")
    chance = _chance_miou(truth)
    assert scores.miou > chance + 0.15, (scores.miou, chance)
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 10 and json.loads(lines[-1])["epoch"] == 10
    assert json.loads(lines[-1])["train_miou"] > json.loads(lines[0])["train_miou"]


def test_resume_is_bit_for_bit(tiny, tmp_path):
    base = {
        "dataset": str(tiny),
        "preset": TINY_PRESET,
        "epochs": 2,
        "batch_size": 2,
        "workers": 0,
        "warmup_epochs": 1,
        "seed": 3,
        "max_scans": 2,
        "val_split": None,
        "quiet": True,
    }
    straight = train(TrainConfig(output=str(tmp_path / "a"), **base))

    class Crash(Exception):
        pass

    def crash(record):
        raise Crash

    with pytest.raises(Crash):
        train(TrainConfig(output=str(tmp_path / "b"), **base), on_epoch=crash)
    with pytest.raises(Exception, match="already holds a run"):
        train(TrainConfig(output=str(tmp_path / "b"), **base))
    seen: list[int] = []
    resumed = train(
        TrainConfig(output=str(tmp_path / "b"), **{**base, "workers": 1}),
        resume=True,
        on_epoch=lambda record: seen.append(record["epoch"]),
    )
    # the resumed run trained only the epoch that was left, from the saved state ...
    assert seen == [2]
    assert resumed.steps == straight.steps == 2
    # ... and still ends bit-identical to the uninterrupted run
    a, _ = load_weights(tmp_path / "a" / "last.safetensors")
    b, _ = load_weights(tmp_path / "b" / "last.safetensors")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the checkpoint is plain tensors and values: it loads with weights_only=True and no allow-list
    ca = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    cb = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    sa, sb = ca["optimizer"]["state"], cb["optimizer"]["state"]
    assert all(torch.equal(sa[k]["exp_avg_sq"], sb[k]["exp_avg_sq"]) for k in sa)
    ha, hb = json.loads(ca["history"]), json.loads(cb["history"])
    assert len(ha) == 2 and [h["loss"] for h in ha] == [h["loss"] for h in hb]
    # fine-tuning starts from given weights: at a vanishing learning rate they barely move
    tuned = train(
        TrainConfig(
            output=str(tmp_path / "c"),
            init_weights=str(tmp_path / "a" / "last.safetensors"),
            **{**base, "epochs": 1, "lr": 1e-12, "min_lr": 1e-12, "max_scans": 1},
        )
    )
    c, _ = load_weights(tuned.last_weights)
    key = (
        "head.classifier.weight"
        if "head.classifier.weight" in a
        else next(k for k in a if k.endswith("weight"))
    )
    assert torch.allclose(a[key], c[key], atol=1e-6)


def test_schedule_warmup_then_cosine():
    s = WarmupCosine.for_epochs(1e-3, 1e-5, warmup_epochs=4, epochs=80, steps_per_epoch=10)
    assert s.warmup_steps == 40 and s.total_steps == 800
    assert s(0) == pytest.approx(1e-3 / 40) and s(39) == pytest.approx(1e-3)
    assert s(40) == pytest.approx(1e-3) and s(799) == pytest.approx(1e-5)
    mid = 40 + (799 - 40) / 2
    assert s(int(mid)) == pytest.approx((1e-3 + 1e-5) / 2, rel=0.01)
    values = [s(i) for i in range(40, 800)]
    assert all(x >= y for x, y in itertools.pairwise(values))


def test_cli_train_and_evaluate(tiny, tmp_path, capsys):
    run = tmp_path / "cli"
    code = main(
        [
            "train",
            str(tiny),
            "-o",
            str(run),
            "--epochs",
            "1",
            "--batch-size",
            "2",
            "--workers",
            "0",
            "--max-scans",
            "2",
            "--threads",
            "2",
            "--quiet",
            "--augment",
            "frustum_mix=1.0",
            "--export",
            str(tmp_path / "small.safetensors"),
            "--export-fp16",
        ]
    )
    assert code == 0
    from harpnext.inference.weights_file import read_metadata

    meta = read_metadata(tmp_path / "small.safetensors")
    assert meta["dtype"] == "float16" and meta["train_steps"] == "1" and meta["train_scans_seen"] == "2"
    assert (tmp_path / "small.safetensors").stat().st_size < 0.6 * (run / "best.safetensors").stat().st_size
    assert (run / "best.safetensors").is_file() and (run / "checkpoint.pt").is_file()
    assert json.loads((run / "config.json").read_text())["augment"] == {"frustum_mix": 1.0}
    capsys.readouterr()
    assert main(["evaluate", str(tiny), "-w", str(run / "best.safetensors"), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"miou", "oacc", "iou"} and out["scans"] == 2
    assert 0 <= out["miou"] <= 1 and 0 <= out["oacc"] <= 1
    assert out["iou"]["bus"] is None or out["iou"]["bus"] == 0.0
    ds = ScanDataset(tiny, "val")
    assert out["points"] == sum(len(ds[i][0]) for i in range(len(ds)))  # the whole split, every point
    # the text report's wording does not depend on the number of scans: one is enough
    assert main(["evaluate", str(tiny), "-w", str(run / "best.safetensors"), "-q", "--max-scans", "1"]) == 0
    text = capsys.readouterr().out
    assert "mIoU" in text and "driv. surf." in text and "traffic cone" in text and "HARP-NeXt" in text


def test_cli_errors(tiny, tmp_path, capsys):
    assert main(["train", str(tmp_path / "missing"), "-o", str(tmp_path / "r")]) == 1
    assert main(["train", str(tiny), "-o", str(tmp_path / "r"), "--resume"]) == 1
    assert main(["train", str(tiny), "-o", str(tmp_path / "r"), "--preset", "nope"]) == 1
    assert main(["train", str(tiny), "-o", str(tmp_path / "r"), "--augment", "bogus=1", "--epochs", "1"]) == 1
    assert main(["evaluate", str(tiny), "-w", str(tmp_path / "none.safetensors")]) == 1
    assert (
        main(
            [
                "train",
                str(tiny),
                "-o",
                str(tmp_path / "r2"),
                "--init",
                str(tmp_path / "none.safetensors"),
            ]
        )
        == 1
    )
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "checkpoint.pt").write_bytes(b"\x80truncated")
    (broken / "config.json").write_text(
        json.dumps(TrainConfig(dataset=str(tiny), output=str(broken)).to_dict())
    )
    assert main(["train", str(tiny), "-o", str(broken), "--resume", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("error:") == 7 and "cannot resume" in err


def test_sampler_shards_and_draws_per_epoch():
    from harpnext.train.trainset import EpochSampler

    s = EpochSampler(10, seed=1, per_epoch=4)
    s.set_epoch(0)
    e0 = [k for _, k in s]
    s.set_epoch(1)
    e1 = [k for _, k in s]
    assert len(e0) == len(e1) == len(s) == 4 and e0 != e1 and len(set(e0)) == 4
    ranks = [list(EpochSampler(7, seed=2, rank=r, world=3, pad=False, shuffle=False)) for r in range(3)]
    assert sorted(k for r in ranks for _, k in r) == list(range(7))  # evaluation: each scan once
    padded = [list(EpochSampler(7, seed=2, rank=r, world=3)) for r in range(3)]
    assert {len(p) for p in padded} == {3} and {k for p in padded for _, k in p} == set(range(7))


def test_train_reads_one_scan_parquet(tiny, tmp_path):
    """One scan-schema Parquet file (the labeller's output form) is a training set on its own."""
    single = sorted((tiny / "train").glob("*.parquet"))[0]
    cfg = TrainConfig(
        dataset=str(single),
        output=str(tmp_path / "run"),
        preset=TINY_PRESET,
        epochs=1,
        batch_size=2,
        workers=0,
        seed=0,
        no_augment=True,
        quiet=True,
    )
    result = train(cfg)
    assert result.steps == len(ScanDataset(single, "train")) // 2
    assert (tmp_path / "run" / "last.safetensors").is_file()
