"""The bundled demonstration weights: small, fp16, labelled as such, and useful on a simulated drive."""

import json

import pytest
import torch

from harpnext.inference.weights_file import DEMO_WEIGHTS, read_metadata
from pipeline.cli import main

pytestmark = pytest.mark.skipif(not DEMO_WEIGHTS.is_file(), reason="no bundled demo weights in this checkout")


def test_demo_weights_file():
    assert DEMO_WEIGHTS.stat().st_size < 12 * 1024 * 1024
    meta = read_metadata(DEMO_WEIGHTS)
    assert meta["preset"] == "nuscenes" and meta["dtype"] == "float16"
    assert "not for real-world logs" in meta["intended_use"]
    assert int(meta["train_steps"]) > 0 and json.loads(meta["train_config"])["preset"] == "nuscenes"


def test_demo_weights_beat_chance_on_a_new_drive(tmp_path, capsys):
    torch.set_num_threads(2)
    log = tmp_path / "drive.mcap"
    assert main(["synth", "--scans", "1", "--seed", "4242", "-o", str(log), "-q"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(log), "--json"]) == 0  # no --weights: the demo weights
    captured = capsys.readouterr()
    assert "demo weights" in captured.err
    out = json.loads(captured.out)
    # chance level: always predicting the majority class (driveable_surface, about 40 % of simulated
    # points) scores IoU = its share on that class and 0 elsewhere: mIoU = 0.4 / (classes present) < 0.1
    present = [v for v in out["iou"].values() if v is not None]
    assert len(present) >= 5 and out["miou"] > 0.4 / len(present) + 0.1
    assert out["miou"] > 0.2 and out["oacc"] > 0.6
    assert out["iou"]["driveable_surface"] > 0.7
