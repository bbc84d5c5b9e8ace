"""Our weights format: round trip, preset and shape checks, corrupt files, the CLI."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

import harpnext.inference.weights_file as weights_file_module
from harpnext import HARPNeXt, Segmenter, get_preset
from harpnext.bench.scangen import generate_scan
from harpnext.data.labelsets import get_labelset
from harpnext.errors import WeightsError
from harpnext.inference.weights_file import (
    check_state_fits,
    demo_weights,
    file_sha256,
    load_into,
    load_weights,
    read_metadata,
    save_weights,
)
from harpnext.version import __version__
from pipeline.cli import main
from tests.helpers.training import TINY_PRESET


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory):
    """Every tensor of the nuScenes network, on the 16 x 96 TINY preset (a fast forward pass)."""
    torch.manual_seed(1)
    model = HARPNeXt(TINY_PRESET)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    path = tmp_path_factory.mktemp("w") / "w.safetensors"
    save_weights(model, path, TINY_PRESET, {"note": "test"})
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
    scan = generate_scan(TINY_PRESET, 2000, seed=5)
    a = Segmenter(TINY_PRESET, "cpu", model=model).predict([scan])[0]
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


# --- small state dicts and files made here, no network: the metadata, dtypes and every error ---


class Tiny(nn.Module):
    """A small stand-in for the network: float weights plus BatchNorm's int64 counter."""

    def __init__(self, preset: str | None = None) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 2)
        self.bn = nn.BatchNorm1d(2)
        if preset is not None:
            self.preset = get_preset(preset)


def write_safetensors(path, metadata: dict[str, str]):
    """A valid safetensors file with the given metadata (written by the real library)."""
    save_file({"a": torch.zeros(2)}, str(path), metadata=metadata)
    return path


def test_metadata_is_exactly_ours(tmp_path):
    path = tmp_path / "w.safetensors"
    preset = get_preset("semantickitti")
    written = save_weights(Tiny(), str(path), preset, {"epoch": 7, 3: "x", "note": "n"})
    assert written == path and isinstance(written, Path)
    labelset = get_labelset(preset.labelset)
    expected = {
        "format": "harpnext-weights",
        "format_version": "1",
        "preset": "semantickitti",
        "preset_config": json.dumps(preset.to_dict(), sort_keys=True),
        "labelset": "semantickitti19",
        "class_names": json.dumps(list(labelset.class_names)),
        "num_classes": "19",
        "harpnext_version": __version__,
        "dtype": "float32",
        "epoch": "7",
        "3": "x",
        "note": "n",
    }
    assert read_metadata(path) == expected
    with safe_open(str(path), framework="pt") as fh:  # the file as the library reads it
        assert fh.metadata() == expected
    assert list(tmp_path.iterdir()) == [path]  # written atomically: no temporary left beside it


def test_tensor_dtypes_on_disk_and_after_loading(tmp_path):
    weight = torch.arange(12, dtype=torch.float32).reshape(4, 3).t() / 7  # not contiguous
    state = {
        "w": weight.requires_grad_(),
        "count": torch.tensor(5),
        "mask": torch.tensor([True, False]),
    }
    half = save_weights(state, tmp_path / "h.safetensors", "nuscenes", dtype=torch.float16)
    raw = load_file(str(half))
    assert raw["w"].dtype == torch.float16 and raw["count"].dtype == torch.int64
    assert raw["mask"].dtype == torch.bool
    loaded, meta = load_weights(half)
    assert meta["dtype"] == "float16" and meta["preset"] == "nuscenes"
    assert loaded["w"].dtype == torch.float32 and torch.equal(loaded["w"], weight.detach().half().float())
    # integer and bool tensors keep their dtype
    assert loaded["count"].dtype == torch.int64 and loaded["count"].item() == 5
    assert loaded["mask"].dtype == torch.bool and loaded["mask"].tolist() == [True, False]
    full = save_weights(state, tmp_path / "f.safetensors", get_preset("nuscenes"))
    assert load_file(str(full))["w"].dtype == torch.float32
    assert read_metadata(full)["dtype"] == "float32"
    assert torch.equal(load_weights(full, "nuscenes")[0]["w"], weight.detach())
    bf16 = save_weights(state, tmp_path / "b.safetensors", "nuscenes", dtype=torch.bfloat16)
    assert read_metadata(bf16)["dtype"] == "bfloat16"


@pytest.mark.parametrize("make", ["missing", "folder"])
def test_missing_file(tmp_path, make):
    path = tmp_path / "w.safetensors"
    if make == "folder":
        path.mkdir()
    with pytest.raises(WeightsError) as err:
        read_metadata(str(path))
    assert str(err.value) == f"{path}: no such weights file"


@pytest.mark.parametrize(
    ("suffix", "hint"),
    [
        (".pth", " (an official .pth checkpoint? convert it with `harpnext weights import`)"),
        (".pt", " (an official .pth checkpoint? convert it with `harpnext weights import`)"),
        (".safetensors", ""),
    ],
)
def test_not_a_safetensors_file(tmp_path, suffix, hint):
    path = tmp_path / f"w{suffix}"
    path.write_bytes(b"garbage")
    with pytest.raises(WeightsError) as err:
        read_metadata(path)
    prefix = f"{path}: not a safetensors weights file{hint}: "
    assert str(err.value).startswith(prefix) and "header" in str(err.value)[len(prefix) :]
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_a_bare_library_error_is_reported_on_one_short_line(tmp_path, monkeypatch):
    import safetensors

    def fail(*args, **kwargs):
        raise RuntimeError("header\n   broken:\t" + "x" * 300)

    monkeypatch.setattr(safetensors, "safe_open", fail)
    path = tmp_path / "w.safetensors"
    path.write_bytes(b"anything")
    with pytest.raises(WeightsError) as err:
        read_metadata(path)
    detail = ("header broken: " + "x" * 300)[:160]
    assert str(err.value) == f"{path}: not a safetensors weights file: {detail}"


def test_foreign_metadata_is_refused(tmp_path):
    path = write_safetensors(tmp_path / "f.safetensors", {"format": "other", "preset": "nuscenes"})
    with pytest.raises(WeightsError) as err:
        read_metadata(path)
    assert str(err.value) == (
        f"{path}: a safetensors file, but not harpnext weights (no 'harpnext-weights' metadata)"
    )


def test_format_version(tmp_path):
    ours = {"format": "harpnext-weights", "preset": "nuscenes"}
    newer = write_safetensors(tmp_path / "v2.safetensors", {**ours, "format_version": "2"})
    with pytest.raises(WeightsError) as err:
        read_metadata(newer)
    assert str(err.value) == (
        f"{newer}: weights format version 2 is newer than this harpnext understands (1); upgrade harpnext"
    )
    # the current version and files without one (older writers) are read
    current = write_safetensors(tmp_path / "v1.safetensors", {**ours, "format_version": "1"})
    assert read_metadata(current)["format_version"] == "1"
    unversioned = write_safetensors(tmp_path / "v0.safetensors", ours)
    assert read_metadata(unversioned) == ours


@pytest.mark.parametrize("preset", ["kitti", None])
def test_unknown_preset_in_metadata(tmp_path, preset):
    meta = {"format": "harpnext-weights", "format_version": "1"}
    if preset is not None:
        meta["preset"] = preset
    path = write_safetensors(tmp_path / "p.safetensors", meta)
    with pytest.raises(WeightsError) as err:
        read_metadata(path)
    assert str(err.value) == f"{path}: unknown preset {preset!r} in metadata"


def test_both_presets_are_known(tmp_path):
    for name in ("nuscenes", "semantickitti"):
        path = save_weights(Tiny(), tmp_path / f"{name}.safetensors", name)
        assert read_metadata(path)["preset"] == name
        state, _ = load_weights(path, get_preset(name))
        assert set(state) == set(Tiny().state_dict())


def test_preset_mismatch_message(tmp_path):
    path = save_weights(Tiny(), tmp_path / "w.safetensors", "nuscenes")
    with pytest.raises(WeightsError) as err:
        load_weights(path, get_preset("semantickitti"))
    assert err.value.message == f"{path}: weights are for preset 'nuscenes', not 'semantickitti'"
    assert err.value.hint == "pass --preset nuscenes (what the weights file records), or leave --preset out"


def test_corrupt_tensor_data(tmp_path, monkeypatch):
    import safetensors.torch

    path = save_weights(Tiny(), tmp_path / "w.safetensors", "nuscenes")

    def fail(*args, **kwargs):
        raise RuntimeError("bad\n  data " + "y" * 300)

    monkeypatch.setattr(safetensors.torch, "load_file", fail)
    with pytest.raises(WeightsError) as err:
        load_weights(path)
    assert str(err.value) == f"{path}: corrupt weights file: " + ("bad data " + "y" * 300)[:160]
    assert err.value.__cause__ is None and err.value.__suppress_context__


class Many(nn.Module):
    """Eight parameters p.p0 .. p.p7 of shape (i + 1, 2)."""

    def __init__(self) -> None:
        super().__init__()
        self.p = nn.ParameterDict({f"p{i}": nn.Parameter(torch.zeros(i + 1, 2)) for i in range(8)})


def test_check_state_fits_names_the_problems():
    model = Many()
    check_state_fits(model.state_dict(), model)  # fits: no error
    state = {k: v for k, v in model.state_dict().items() if k not in ("p.p0", "p.p1", "p.p2", "p.p3", "p.p7")}
    state.update({f"q.{c}": torch.zeros(1) for c in "ebdca"})
    for k in ("p.p4", "p.p5", "p.p6"):
        state[k] = torch.zeros(2, int(k[-1]) + 1)
    with pytest.raises(WeightsError) as err:
        check_state_fits(state, model)
    assert str(err.value) == (
        "weights do not fit the network: 5 missing (p.p0, p.p1, p.p2, p.p3); "
        "5 unexpected (q.a, q.b, q.c, q.d); "
        "3 of another shape (p.p4 (2, 5) != (5, 2), p.p5 (2, 6) != (6, 2), p.p6 (2, 7) != (7, 2))"
    )
    one = dict(model.state_dict())
    one["p.p0"] = torch.zeros(3)
    with pytest.raises(WeightsError) as err:
        check_state_fits(one, model, "w.safetensors")
    assert str(err.value) == "w.safetensors do not fit the network: 1 of another shape (p.p0 (3,) != (1, 2))"
    shapes = dict(model.state_dict())
    for k in ("p.p1", "p.p2", "p.p3", "p.p4"):
        shapes[k] = torch.zeros(1)
    with pytest.raises(WeightsError) as err:
        check_state_fits(shapes, model)
    # at most three mis-shaped keys are named
    assert str(err.value) == (
        "weights do not fit the network: 4 of another shape "
        "(p.p1 (1,) != (2, 2), p.p2 (1,) != (3, 2), p.p3 (1,) != (4, 2))"
    )


def test_load_into_checks_preset_and_shapes(tmp_path):
    torch.manual_seed(3)
    source = Tiny()
    path = save_weights(source, tmp_path / "w.safetensors", "nuscenes", {"note": "t"})
    target = Tiny("nuscenes")
    meta = load_into(target, path)
    assert meta["note"] == "t" and meta["preset"] == "nuscenes"
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key
    plain = Tiny()  # no preset attribute: any preset's file is loaded
    load_into(plain, path)
    assert torch.equal(plain.lin.weight, source.lin.weight)
    with pytest.raises(WeightsError, match="preset 'nuscenes', not 'semantickitti'"):
        load_into(Tiny("semantickitti"), path)
    with pytest.raises(WeightsError) as err:
        load_into(Many(), path)
    assert str(err.value).startswith(f"{path} do not fit the network: 8 missing (p.p0, ")


def test_demo_weights(monkeypatch, tmp_path):
    assert demo_weights() == weights_file_module.DEMO_WEIGHTS and demo_weights().is_file()
    monkeypatch.setattr(weights_file_module, "DEMO_WEIGHTS", tmp_path / "none.safetensors")
    with pytest.raises(WeightsError) as err:
        demo_weights()
    assert str(err.value) == "no bundled demo weights in this install; pass a weights file"
    (tmp_path / "folder.safetensors").mkdir()
    monkeypatch.setattr(weights_file_module, "DEMO_WEIGHTS", tmp_path / "folder.safetensors")
    with pytest.raises(WeightsError):
        demo_weights()


@pytest.mark.parametrize("size", [0, 5, (1 << 20) * 2 + 3])
def test_file_sha256(tmp_path, size):
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    path = tmp_path / "blob"
    path.write_bytes(data)
    assert file_sha256(str(path)) == hashlib.sha256(data).hexdigest()
