"""A weights file runs on the preset it records (``preset_config``), not only on the one it names."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from harpnext import HARPNeXt, Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.errors import WeightsError
from harpnext.inference.weights_file import file_preset, network_from_weights, read_metadata, save_weights
from harpnext.presets import NUSCENES, PRESETS, Preset
from harpnext.train.export import export_run_weights
from pipeline.cli import main
from tests.helpers.training import MICRO_PRESET, TINY_PRESET


def _saved(preset: Preset, path: Path, seed: int = 0) -> tuple[HARPNeXt, Path]:
    torch.manual_seed(seed)
    model = HARPNeXt(preset).eval()
    return model, save_weights(model, path, preset)


def test_a_custom_preset_file_runs_on_its_own_preset(tmp_path):
    preset = MICRO_PRESET  # another image size and other channel widths than the nuScenes preset
    model, path = _saved(preset, tmp_path / "w.safetensors")
    seg = Segmenter.from_weights(path, device="cpu", preset="nuscenes")  # the name it records
    assert seg.preset == preset and seg.preset != NUSCENES
    assert (seg.preset.height, seg.preset.width, seg.preset.channels) == (
        preset.height,
        preset.width,
        preset.channels,
    )
    scan = generate_scan(preset, 3000, seed=2)
    got = seg.predict([scan])[0]
    want = Segmenter(preset, "cpu", model=model).predict([scan])[0]
    np.testing.assert_array_equal(got.labels, want.labels)
    np.testing.assert_allclose(got.scores, want.scores, atol=1e-5)
    with pytest.raises(WeightsError, match="not 'semantickitti'"):
        Segmenter.from_weights(path, device="cpu", preset="semantickitti")


def test_cli_info_and_run_export_keep_the_files_preset(tmp_path, capsys):
    _, path = _saved(MICRO_PRESET, tmp_path / "run" / "best.safetensors")
    assert main(["weights", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["range_image"] == "8 x 32" and info["params"] < 100_000
    copy = export_run_weights(tmp_path / "run", tmp_path / "copy.safetensors", fp16=True)
    assert file_preset(read_metadata(copy)) == MICRO_PRESET
    assert network_from_weights(copy)[0].preset == MICRO_PRESET


def test_a_file_without_preset_config_keeps_the_named_preset(tmp_path):
    _, path = _saved(TINY_PRESET, tmp_path / "w.safetensors")
    assert network_from_weights(path)[0].preset == TINY_PRESET  # with it: 16 x 96
    meta = read_metadata(path)
    del meta["preset_config"]
    save_file(load_file(str(path)), str(path), metadata=meta)
    assert Segmenter.from_weights(path, device="cpu").preset == NUSCENES


def test_from_dict_reads_to_dict_back():
    for preset in (*PRESETS.values(), TINY_PRESET, MICRO_PRESET):
        assert Preset.from_dict(json.loads(json.dumps(preset.to_dict()))) == preset
    older = {k: v for k, v in TINY_PRESET.to_dict().items() if k not in ("bn_eps", "bn_momentum")}
    assert Preset.from_dict(older) == TINY_PRESET  # fields a file lacks keep the named preset's values
    assert Preset.from_dict({**NUSCENES.to_dict(), "height": 16}) == replace(NUSCENES, height=16)


BAD_CONFIGS = {
    "not JSON": ("{height", "not JSON"),
    "not an object": ("[1, 2]", "no known preset"),
    "unknown name": (json.dumps({**NUSCENES.to_dict(), "name": "kitti"}), "no known preset"),
    "other name than the file's": (json.dumps(PRESETS["semantickitti"].to_dict()), "the file for 'nuscenes'"),
    "unknown field": (json.dumps({**NUSCENES.to_dict(), "depth": 3}), "unknown field"),
    "height a string": (json.dumps({**NUSCENES.to_dict(), "height": "32"}), "'height'"),
    "width zero": (json.dumps({**NUSCENES.to_dict(), "width": 0}), "'width'"),
    "bool as an int": (json.dumps({**NUSCENES.to_dict(), "channels": True}), "'channels'"),
    "int as a bool": (json.dumps({**NUSCENES.to_dict(), "block_bias": 1}), "'block_bias'"),
    "short tuple": (json.dumps({**NUSCENES.to_dict(), "strides": [1, 2]}), "'strides'"),
    "float NaN": (json.dumps({**NUSCENES.to_dict(), "fov_up_deg": float("nan")}), "'fov_up_deg'"),
    "labelset unknown": (json.dumps({**NUSCENES.to_dict(), "labelset": "mine"}), "unknown label set"),
    "classes off": (json.dumps({**NUSCENES.to_dict(), "num_classes": 3}), "3 classes"),
}


@pytest.mark.parametrize("config, message", BAD_CONFIGS.values(), ids=BAD_CONFIGS.keys())
def test_a_corrupt_preset_config_is_one_line_weights_error(tmp_path, capsys, config, message):
    path = save_weights(
        {"a": torch.zeros(2)}, tmp_path / "w.safetensors", "nuscenes", {"preset_config": config}
    )
    with pytest.raises(WeightsError, match=message) as caught:
        Segmenter.from_weights(path, device="cpu")
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)
    assert main(["weights", "info", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "Traceback" not in err[0]
