"""Distillation to the start weights while fine-tuning: the loss itself, the frozen teacher, and a
tiny fine-tune (4 epochs of 3 scans) whose predictions stay nearer the start network's with it
than without it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from harpnext.data import ScanDataset
from harpnext.errors import InputError
from harpnext.inference.weights_file import load_weights
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import preprocess
from harpnext.train.export import export_weights
from harpnext.train.finetune import FINETUNE, finetune, finetune_config
from harpnext.train.loop import TrainConfig, build_teacher
from harpnext.train.losses import distillation_loss
from tests.helpers.training import MICRO_PRESET, write_street_dataset


def test_distillation_loss_is_zero_only_on_the_teachers_logits() -> None:
    torch.manual_seed(0)
    teacher = torch.randn(50, 6)
    assert float(distillation_loss(teacher.clone(), teacher)) == pytest.approx(0.0, abs=1e-6)
    student = torch.randn(50, 6, requires_grad=True)
    loss = distillation_loss(student, teacher)
    before = float(loss.detach())
    assert before > 0.05
    loss.backward()  # a step down the gradient brings the student nearer the teacher
    assert student.grad is not None
    stepped = (student - 2.0 * student.grad).detach()
    assert float(distillation_loss(stepped, teacher)) < before
    assert float(distillation_loss(torch.zeros(0, 6), torch.zeros(0, 6))) == 0.0


def test_the_teacher_is_the_start_network_frozen(tmp_path: Path) -> None:
    torch.manual_seed(3)
    start = export_weights(HARPNeXt(MICRO_PRESET), tmp_path / "w.safetensors", MICRO_PRESET, {})
    base = TrainConfig(dataset="ds", output=str(tmp_path / "run"), preset=MICRO_PRESET)
    assert build_teacher(replace(base, init_weights=str(start)), MICRO_PRESET, torch.device("cpu")) is None
    with pytest.raises(InputError, match="start weights"):
        build_teacher(replace(base, loss={"distill": 1.0}), MICRO_PRESET, torch.device("cpu"))
    cfg = replace(base, init_weights=str(start), loss={"distill": 1.0})
    teacher = build_teacher(cfg, MICRO_PRESET, torch.device("cpu"))
    assert teacher is not None and not teacher.training
    assert not any(p.requires_grad for p in teacher.parameters())
    state = load_weights(start)[0]
    assert all(torch.equal(v, state[k]) for k, v in teacher.state_dict().items() if k in state)


def _disagreement(start: Path, tuned: Path, root: Path) -> float:
    """Mean KL of ``tuned``'s point predictions from ``start``'s over the scans of ``root``."""
    nets = []
    for w in (start, tuned):
        net = HARPNeXt(MICRO_PRESET)
        net.load_state_dict(load_weights(w)[0])
        nets.append(net.eval())
    ds, total = ScanDataset(root, "train"), 0.0
    with torch.no_grad():
        for i in range(len(ds)):
            pts, _ = ds[i]
            pb = preprocess(torch.from_numpy(pts), [len(pts)], MICRO_PRESET)
            a, b = (net(pb, with_aux=False)["logits"] for net in nets)
            total += float(distillation_loss(b, a))
    return total / len(ds)


def test_distillation_keeps_the_start_networks_predictions(tmp_path: Path) -> None:
    torch.set_num_threads(2)
    root = write_street_dataset(tmp_path / "ds", train=3, val=0, seed=2)
    torch.manual_seed(5)
    start = export_weights(HARPNeXt(MICRO_PRESET), tmp_path / "start.safetensors", MICRO_PRESET, {})
    # frozen statistics in both runs: moving ones change the eval-mode outputs whatever the loss
    recipe = replace(FINETUNE, scans_seen=12, lr=1e-2, min_lr=1e-3, bn_frozen=True)
    kept = {}
    for name, loss in (("plain", {}), ("distilled", {"distill": 20.0})):
        config = TrainConfig(
            dataset=str(root),
            output=str(tmp_path / name),
            preset=MICRO_PRESET,
            init_weights=str(start),
            loss=loss,
            quiet=True,
        )
        finetune(finetune_config(config, frozenset({"loss"}), recipe))
        kept[name] = _disagreement(start, tmp_path / name / "best.safetensors", root)
    first = (tmp_path / "distilled" / "metrics.jsonl").read_text().splitlines()[0]
    assert '"distill"' in first and '"distill"' not in (tmp_path / "plain" / "metrics.jsonl").read_text()
    assert kept["distilled"] < 0.7 * kept["plain"], kept  # measured: 0.24 against 0.52
