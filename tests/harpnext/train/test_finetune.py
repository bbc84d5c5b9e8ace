"""The fine-tuning recipe: its settings for a few scans, what the caller gave stays (even at the
default's value), and a run on a tiny dataset that must change the start weights and lower the loss."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from harpnext.data import ScanDataset
from harpnext.errors import InputError
from harpnext.inference.weights_file import load_weights
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import preprocess
from harpnext.train.export import export_weights
from harpnext.train.finetune import FINETUNE, describe, finetune, finetune_config
from harpnext.train.loop import TrainConfig, TrainResult
from harpnext.train.losses import LossWeights, harpnext_loss
from tests.helpers.training import MICRO_PRESET, write_street_dataset


def test_the_recipe_for_six_scans_is_the_measured_one() -> None:
    s = FINETUNE.settings(6)
    assert (s["epochs"], s["lr"], s["warmup_epochs"], s["bn_momentum"]) == (24, 3e-4, 1.0, 0.1)
    assert not s["bn_frozen"] and s["crop"] is None and s["augment"] == {}
    assert not s["no_augment"] and s["batch_size"] == 2 and s["workers"] == 0
    assert FINETUNE.epochs_for(300) == 3 and FINETUNE.epochs_for(1) == 40


def test_settings_the_caller_gave_stay(tmp_path: Path) -> None:
    base = TrainConfig(dataset="ds", output=str(tmp_path), init_weights="w.safetensors")
    cfg = finetune_config(replace(base, lr=1e-4, epochs=12), frozenset({"lr", "epochs"}), scans=6)
    assert (cfg.lr, cfg.epochs, cfg.bn_momentum, cfg.batch_size) == (1e-4, 12, 0.1, 2)
    line = describe(cfg, 6)
    assert "12 epochs, lr 0.0001" in line and "BatchNorm momentum 0.1" in line, line
    assert "augmentation on," not in line and line.endswith("augmentation on"), line
    # given at TrainConfig's default value (lr 1e-3, batch 4): still the caller's
    cfg = finetune_config(base, frozenset({"lr", "batch_size"}), scans=6)
    assert (cfg.lr, cfg.batch_size, cfg.epochs, cfg.bn_momentum) == (1e-3, 4, 24, 0.1)
    # not given: the recipe's, even where the config holds another value
    assert finetune_config(replace(base, lr=1e-4), frozenset(), scans=6).lr == 3e-4
    # augmentation settings given: over the recipe's, not instead of them
    recipe = replace(FINETUNE, augment=(("frustum_mix", 0.0),))
    cfg = finetune_config(replace(base, augment={"rotate": 0.5}), frozenset({"augment"}), recipe, scans=6)
    assert cfg.augment == {"frustum_mix": 0.0, "rotate": 0.5}
    assert "augmentation on (frustum_mix 0, rotate 0.5)" in describe(cfg, 6)
    with pytest.raises(InputError, match="--init"):
        finetune_config(replace(base, init_weights=None), frozenset(), scans=6)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(2)
    return write_street_dataset(tmp_path_factory.mktemp("ft") / "ds", train=4, val=0, seed=1)


def _start_weights(path: Path) -> Path:
    torch.manual_seed(5)
    return export_weights(HARPNeXt(MICRO_PRESET), path, MICRO_PRESET, {})


def _loss(weights: Path, root: Path) -> float:
    """The training loss of ``weights`` over the scans of ``root`` (no augmentation, eval mode)."""
    state, _ = load_weights(weights)
    model = HARPNeXt(MICRO_PRESET)
    model.load_state_dict(state)
    model.eval()
    ds = ScanDataset(root, "train")
    total = 0.0
    with torch.no_grad():
        for i in range(len(ds)):
            pts, lab = ds[i]
            pb = preprocess(torch.from_numpy(pts), [len(pts)], MICRO_PRESET)
            out = model(pb, with_aux=True)
            labels = torch.from_numpy(lab.astype(np.int64))
            loss, _ = harpnext_loss(out["logits"], out["aux"], labels, pb.pixel, LossWeights(), 255)
            total += float(loss)
    return total / len(ds)


def test_finetune_changes_the_weights_and_lowers_the_loss(tiny: Path, tmp_path: Path) -> None:
    start = _start_weights(tmp_path / "start.safetensors")
    # 8 epochs of 4 scans: the test's budget; the start network is random, far from an optimum: a
    # learning rate that moves it within that budget
    recipe = replace(FINETUNE, scans_seen=32, lr=1e-3, min_lr=1e-4)
    config = TrainConfig(
        dataset=str(tiny),
        output=str(tmp_path / "run"),
        preset=MICRO_PRESET,
        init_weights=str(start),
        quiet=True,
    )
    result = finetune(finetune_config(config, frozenset(), recipe))
    assert result.epochs_done == 8 and result.steps == 16
    run = tmp_path / "run"
    # no validation split: the weights kept are the last epoch's
    assert (run / "best.safetensors").read_bytes() == (run / "last.safetensors").read_bytes()
    before, after = load_weights(start)[0], load_weights(run / "best.safetensors")[0]
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert len(changed) > 0.9 * len(before)
    before_loss, after_loss = _loss(start, tiny), _loss(run / "best.safetensors", tiny)
    assert after_loss < 0.8 * before_loss, (before_loss, after_loss)


def test_cli_finetune_needs_start_weights(
    tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from pipeline.cli import main

    assert main(["train", str(tiny), "--finetune", "-o", str(tmp_path / "run"), "-q"]) == 1
    assert "--init" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_cli_finetune_keeps_options_given_at_their_default(
    tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--lr 1e-3 --batch-size 4`` are the trainer's defaults, given: the run trains with them and
    says so; options not given take the recipe's values. Checked before training starts."""
    import harpnext.train.finetune as ft
    from pipeline.cli import main

    seen: list[TrainConfig] = []

    def fake_finetune(config: TrainConfig, **_: object) -> TrainResult:
        seen.append(config)
        return TrainResult(Path(config.output), 0, 0, None, None, None, [])

    monkeypatch.setattr(ft, "finetune", fake_finetune)
    args = ["train", str(tiny), "--init", "w.safetensors", "--finetune", "--lr", "1e-3", "--batch-size", "4"]
    assert main([*args, "-o", str(tmp_path / "run")]) == 0
    (cfg,) = seen
    assert (cfg.lr, cfg.batch_size) == (1e-3, 4)
    assert (cfg.epochs, cfg.bn_momentum, cfg.warmup_epochs, cfg.workers) == (36, 0.1, 1.0, 0)
    line = capsys.readouterr().err
    assert "fine-tuning 4 scans: 36 epochs, lr 0.001 " in line, line
    assert "batch 4" in line, line
