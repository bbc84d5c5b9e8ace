"""Our weights format: round trip, preset and shape checks, corrupt files, the CLI."""

import json

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, Segmenter
from harpnext.bench.scangen import generate_scan
from harpnext.errors import WeightsError
from harpnext.inference.weights_file import load_into, load_weights, read_metadata, save_weights
from pipeline.cli import main


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory):
    torch.manual_seed(1)
    model = HARPNeXt("nuscenes")
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    path = tmp_path_factory.mktemp("w") / "w.safetensors"
    save_weights(model, path, "nuscenes", {"note": "test"})
    return path, model


def test_round_trip_is_exact(weights_file):
    path, model = weights_file
    state, meta = load_weights(path, "nuscenes")
    assert meta["preset"] == "nuscenes" and meta["format_version"] == "1" and meta["note"] == "test"
    assert json.loads(meta["class_names"])[0] == "barrier"
    for key, value in model.state_dict().items():
        assert torch.equal(state[key], value), key
    fresh = HARPNeXt("nuscenes")
    load_into(fresh, path)
    scan = generate_scan(fresh.preset, 2000, seed=5)
    a = Segmenter("nuscenes", "cpu", model=model).predict([scan])[0]
    b = Segmenter.from_weights(path, device="cpu").predict([scan])[0]
    np.testing.assert_array_equal(a.labels, b.labels)
    assert Segmenter.from_weights(path, device="cpu").weights_sha256 is not None


def test_fp16_file_is_half_size_and_close(weights_file, tmp_path):
    path, model = weights_file
    half = save_weights(model, tmp_path / "h.safetensors", "nuscenes", dtype=torch.float16)
    assert half.stat().st_size < 0.55 * path.stat().st_size
    state, meta = load_weights(half)
    assert meta["dtype"] == "float16" and state["head.classifier.weight"].dtype == torch.float32
    torch.testing.assert_close(
        state["head.classifier.weight"], model.head.classifier.weight, atol=1e-3, rtol=1e-3
    )


def test_preset_mismatch_is_refused(weights_file):
    path, _ = weights_file
    with pytest.raises(WeightsError, match="preset 'nuscenes', not 'semantickitti'"):
        load_weights(path, "semantickitti")
    with pytest.raises(WeightsError):
        load_into(HARPNeXt("semantickitti"), path)


def test_shape_mismatch_is_refused(tmp_path):
    state = HARPNeXt("nuscenes").state_dict()
    state["head.classifier.weight"] = torch.zeros(3, 64)
    del state["aux_heads.heads.0.bias"]
    path = tmp_path / "bad.safetensors"
    save_weights(state, path, "nuscenes")
    with pytest.raises(WeightsError, match=r"missing.*aux_heads\.heads\.0\.bias.*another shape"):
        Segmenter.from_weights(path, device="cpu")


@pytest.mark.parametrize(
    "content", [b"", b"not a weights file at all", b"\x08\x00\x00\x00\x00\x00\x00\x00{}"]
)
def test_corrupt_files(tmp_path, content):
    path = tmp_path / "x.safetensors"
    path.write_bytes(content)
    with pytest.raises(WeightsError):
        read_metadata(path)


def test_truncated_file(weights_file, tmp_path):
    path, _ = weights_file
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(WeightsError):
        Segmenter.from_weights(cut, device="cpu")


def test_foreign_safetensors_is_refused(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "foreign.safetensors"
    save_file({"a": torch.zeros(2)}, str(path))
    with pytest.raises(WeightsError, match="not harpnext weights"):
        read_metadata(path)


def test_cli_info_and_errors(weights_file, tmp_path, capsys):
    path, _ = weights_file
    assert main(["weights", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["preset"] == "nuscenes" and info["params"] == 5_381_392 and len(info["sha256"]) == 64
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"garbage")
    assert main(["weights", "info", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "Traceback" not in err[0]
    assert main(["weights", "info"]) == 2
