"""The network: parameter counts, output shapes, gradients reaching every parameter (fp32 and under
autocast)."""

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, count_parameters, get_preset
from harpnext.bench.scangen import generate_scan
from harpnext.model.preprocess import preprocess
from tests.helpers.training import TINY_PRESET


@pytest.mark.parametrize("name, expected", [("nuscenes", 5_381_392), ("semantickitti", 5_404_639)])
def test_parameter_count_matches_official(name, expected):
    assert count_parameters(HARPNeXt(name)) == expected


@pytest.mark.parametrize("name", ["nuscenes", "semantickitti"])
def test_output_shapes(name):
    preset = get_preset(name)
    model = HARPNeXt(preset).eval()
    scans = [generate_scan(preset, 3000, seed=1), generate_scan(preset, 2000, seed=2)]
    points = torch.from_numpy(np.concatenate(scans))
    batch = preprocess(points, [3000, 2000], preset)
    with torch.inference_mode():
        out = model(batch)
    assert out["logits"].shape == (5000, preset.num_classes)
    assert len(out["aux"]) == 4
    for aux in out["aux"]:
        assert aux.shape == (2, preset.num_classes, preset.height, preset.width)
    assert torch.isfinite(out["logits"]).all()


@pytest.mark.parametrize("autocast", [False, True])  # fp32; mixed precision (train --precision bf16)
def test_one_training_step_reaches_every_parameter(autocast):
    # every layer of the nuScenes network on a 16 x 96 range image: bf16 is emulated on CPUs without
    # AMX or AVX-512 BF16, where the full image takes minutes
    preset = TINY_PRESET
    torch.manual_seed(0)
    model = HARPNeXt(preset).train()
    scans = [generate_scan(preset, 4000, seed=3), generate_scan(preset, 3000, seed=4)]
    batch = preprocess(torch.from_numpy(np.concatenate(scans)), [4000, 3000], preset)
    target = torch.randint(0, preset.num_classes, (7000,))
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        out = model(batch)
        loss = torch.nn.functional.cross_entropy(out["logits"].float(), target)
        for aux in out["aux"]:
            loss = loss + aux.float().mean()
    assert out["logits"].dtype == (torch.bfloat16 if autocast else torch.float32)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert missing == []
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    before = model.head.classifier.weight.detach().clone()
    opt.step()
    assert not torch.equal(before, model.head.classifier.weight)
