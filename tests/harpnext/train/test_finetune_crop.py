"""Training on range-image windows and with frozen modules: the window holds exactly the points the
network's projection puts there, labels stay with their points, and a run trains only what is not
frozen (modules, BatchNorm statistics)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from harpnext.errors import InputError
from harpnext.inference.weights_file import load_weights
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import preprocess
from harpnext.train.crop import check_columns, crop_batch, crop_scan
from harpnext.train.export import export_weights
from harpnext.train.finetune import FINETUNE, describe, finetune_config
from harpnext.train.loop import TrainConfig, train
from tests.helpers.training import MICRO_PRESET, TINY_PRESET, aligned, ring_scan, write_street_dataset


def test_a_window_holds_the_points_of_its_columns_with_their_labels() -> None:
    rng = np.random.default_rng(0)
    points, labels = ring_scan(rng, beams=16, columns=360)
    original = np.ones(len(points), dtype=bool)
    out, lab, orig = crop_scan(points, labels, original, rng, 32, TINY_PRESET)
    # 32 of 96 columns: about a third of the scan, every label still that of its point
    assert 0.3 < len(out) / len(points) < 0.37 and len(lab) == len(orig) == len(out)
    assert aligned(out, lab) and orig.all()
    pb = crop_batch(preprocess(torch.from_numpy(out), [len(out)], TINY_PRESET), 32)
    assert pb.width == 32 and int(pb.cols.max()) < 32
    assert int(pb.pixel.max()) < TINY_PRESET.height * 32 and int(pb.pixel_count.sum()) == len(out)
    # every point keeps its row and the features of the full image
    full = preprocess(torch.from_numpy(out), [len(out)], TINY_PRESET)
    assert torch.equal(pb.rows, full.rows) and torch.equal(pb.features, full.features)


def test_windows_differ_between_draws() -> None:
    points, labels = ring_scan(np.random.default_rng(0), beams=16, columns=360)
    original = np.ones(len(points), dtype=bool)
    a = crop_scan(points, labels, original, np.random.default_rng(1), 32, TINY_PRESET)[1]
    b = crop_scan(points, labels, original, np.random.default_rng(2), 32, TINY_PRESET)[1]
    assert set(a.tolist()) != set(b.tolist())  # other azimuth sectors, so other ring labels


@pytest.mark.parametrize("columns", [0, 12, 104])
def test_a_window_is_a_multiple_of_the_stride_within_the_image(columns: int) -> None:
    with pytest.raises(InputError, match="multiple of 8"):
        check_columns(columns, TINY_PRESET)


def test_a_cropped_run_trains_only_what_is_not_frozen(tmp_path: Path) -> None:
    torch.set_num_threads(2)
    ds = write_street_dataset(tmp_path / "ds", train=2, val=0, seed=3)
    torch.manual_seed(5)
    start = export_weights(HARPNeXt(MICRO_PRESET), tmp_path / "start.safetensors", MICRO_PRESET, {})
    config = TrainConfig(
        dataset=str(ds),
        output=str(tmp_path / "run"),
        preset=MICRO_PRESET,
        init_weights=str(start),
        epochs=1,
        batch_size=2,
        workers=0,
        crop=16,
        freeze=["encoder"],
        bn_frozen=True,
        quiet=True,
    )
    result = train(config)
    assert result.steps == 1
    before, after = load_weights(start)[0], load_weights(tmp_path / "run" / "last.safetensors")[0]
    frozen = [k for k in before if k.startswith("encoder.") and "running" not in k and "tracked" not in k]
    trained = [k for k in before if k.startswith("backbone.") and k.endswith("weight")]
    assert frozen and all(torch.equal(before[k], after[k]) for k in frozen)
    assert sum(not torch.equal(before[k], after[k]) for k in trained) > 0.9 * len(trained)
    # BatchNorm frozen: every running statistic is still the start weights'
    stats = [k for k in before if k.endswith(("running_mean", "running_var"))]
    assert stats and all(torch.equal(before[k], after[k]) for k in stats)
    with pytest.raises(InputError, match="no such module"):
        train(replace(config, output=str(tmp_path / "r2"), freeze=["stem"]))


def test_a_recipe_with_windows_takes_a_share_of_each_presets_width(tmp_path: Path) -> None:
    recipe = replace(FINETUNE, crop=1 / 3, bn_frozen=True)
    assert recipe.settings(6)["crop"] == 160 and FINETUNE.settings(6)["crop"] is None
    # a multiple of the network's stride of 8, at least one stride
    assert recipe.columns_for("semantickitti") == 168 and recipe.columns_for(MICRO_PRESET) == 8
    base = TrainConfig(dataset="ds", output=str(tmp_path), init_weights="w.safetensors")
    cfg = finetune_config(base, frozenset(), recipe, scans=6)
    assert (cfg.crop, cfg.bn_frozen) == (160, True)
    assert "6 scans (windows of 160 of 480 columns)" in describe(cfg, 6) and "BatchNorm frozen" in describe(
        cfg, 6
    )
    # a BatchNorm momentum given: the statistics move at that momentum
    cfg = finetune_config(replace(base, bn_momentum=0.05), frozenset({"bn_momentum"}), recipe, scans=6)
    assert (cfg.bn_frozen, cfg.bn_momentum) == (False, 0.05)
