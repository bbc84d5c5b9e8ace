"""Proof that we implement HARP-NeXt: the official code's numbers, reproduced from its checkpoint.

Uses ../shared/reference (skipped cleanly where it is absent).
"""

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, Segmenter, get_preset
from harpnext.errors import WeightsError
from harpnext.inference.official_import import (
    checkpoint_facts,
    convert_official_state,
    infer_preset,
    load_official_checkpoint,
    map_official_key,
    network_state,
    read_official_checkpoint,
    resolve_checkpoint_path,
)
from harpnext.model.preprocess import preprocess
from harpnext.model.projection import spherical_projection
from pipeline.cli import main
from tests.helpers.checkpoints import write_save_state_checkpoint
from tests.helpers.shared import missing_shared

CASES = ["nuscenes", "semantickitti"]


def case(shared, name):
    folder = shared / "reference" / name
    if not (folder / "case.npz").is_file():
        missing_shared(f"shared/reference/{name}/case.npz")
    return folder, np.load(folder / "case.npz")


@pytest.mark.parametrize("name", CASES)
def test_projection_gives_official_pixels(shared, name):
    _, data = case(shared, name)
    preset = get_preset(name)
    assert (int(data["H"]), int(data["W"])) == (preset.height, preset.width)
    assert (float(data["fov_up"]), float(data["fov_down"])) == (
        preset.fov_up_deg,
        preset.fov_down_deg,
    )
    rows, cols = spherical_projection(
        torch.from_numpy(data["points"][:, :3]),
        preset.height,
        preset.width,
        preset.fov_up,
        preset.fov_down,
    )
    ours = np.stack([rows.numpy(), cols.numpy()], axis=1)
    assert (ours != data["coords"]).any(axis=1).sum() == 0


@pytest.mark.parametrize("name", CASES)
def test_network_reproduces_official_logits_and_aux(shared, name):
    folder, data = case(shared, name)
    model = HARPNeXt(name).eval()
    official = read_official_checkpoint(folder / "official_state_dict.pt")
    model.load_state_dict(convert_official_state(official, model.state_dict()))
    points = torch.from_numpy(data["points"])
    with torch.inference_mode():
        out = model(preprocess(points, [len(points)], model.preset))
    ref = data["logits"]
    assert np.abs(out["logits"].numpy() - ref).max() <= 1e-4 * np.abs(ref).max()
    for i in range(4):
        r = data[f"aux{i}"]
        assert np.abs(out["aux"][i].numpy() - r).max() <= 1e-4 * np.abs(r).max(), f"aux{i}"


def test_every_official_key_maps(shared):
    folder, _ = case(shared, "nuscenes")
    keys = [line.split("\t")[0] for line in (folder / "state_dict_keys.txt").read_text().splitlines() if line]
    ours = set(HARPNeXt("nuscenes").state_dict())
    mapped = [map_official_key(k) for k in keys]
    assert None not in mapped and set(mapped) == ours and len(set(mapped)) == len(keys)


def test_import_refuses_incomplete_checkpoint(shared, tmp_path, capsys):
    folder, _ = case(shared, "nuscenes")
    net = torch.load(folder / "official_state_dict.pt", weights_only=True)["net"]
    net.pop("decode_head.conv_seg.bias")
    net["backbone.extra_layer.weight"] = torch.zeros(1)
    path = tmp_path / "broken.pth"
    torch.save({"net": net}, path)
    out = tmp_path / "x.safetensors"
    assert main(["weights", "import", str(path), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "missing: head.classifier.bias" in err and "backbone.extra_layer.weight" in err
    assert not out.exists()


class Boom:
    """An arbitrary object whose unpickling would run code."""

    def __reduce__(self):
        return (print, ("executed",))


class Opaque:
    """An arbitrary class instance, pickled by reference to its class."""


@pytest.mark.parametrize(
    ("payload", "named"),
    [
        (Boom(), "print"),
        (Opaque(), "Opaque"),
        (np.arange(3.0), "numpy._core.multiarray._reconstruct"),
    ],
)
def test_import_refuses_pickled_objects(tmp_path, capsys, payload, named):
    path = tmp_path / "evil.pth"
    torch.save({"net": {}, "best_miou": np.float64(1.0), "extra": payload}, path)
    with pytest.raises(WeightsError, match=f"refused to unpickle .*{named}"):
        read_official_checkpoint(path)
    out = tmp_path / "x.safetensors"
    assert main(["weights", "import", str(path), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_protocol_4_pickle_is_refused_in_one_line(tmp_path):
    import pickle

    path = tmp_path / "evil.pth"
    with open(path, "wb") as fh:
        pickle.dump({"net": Boom()}, fh, protocol=4)
    with pytest.raises(WeightsError, match="unsupported pickle content"):
        read_official_checkpoint(path)


# The authors publish run folders such as these; the importer takes the folder or the file inside it.
PRETRAINED = {
    "nuscenes": "harpnext-nuscenes-32x480",
    "semantickitti": "harpnext-cutmix-semantickitti-64x512",
}


@pytest.mark.parametrize("name", CASES)
def test_authors_save_state_folder_imports_and_reproduces_logits(shared, tmp_path, name):
    folder, data = case(shared, name)
    net = torch.load(folder / "official_state_dict.pt", weights_only=True)["net"]
    run = tmp_path / "pretrained" / PRETRAINED[name]
    run.mkdir(parents=True)
    write_save_state_checkpoint(net, run / "ckpt_best.pth")
    out = tmp_path / "ours.safetensors"
    # No --preset: the preset comes from the tensor shapes.
    assert main(["weights", "import", str(run), "-o", str(out)]) == 0
    seg = Segmenter.from_weights(out, device="cpu")
    assert seg.preset.name == name
    logits = seg.logits(data["points"])
    assert np.abs(logits - data["logits"]).max() <= 1e-4 * np.abs(data["logits"]).max()
    from harpnext.inference.weights_file import read_metadata

    meta = read_metadata(out)
    assert meta["source"] == "official checkpoint ckpt_best.pth"
    assert float(meta["official_best_miou"]) == pytest.approx(60.0) and meta["official_epoch"] == "7"


def test_folder_falls_back_to_ckpt_last(shared, tmp_path):
    folder, _ = case(shared, "nuscenes")
    net = torch.load(folder / "official_state_dict.pt", weights_only=True)["net"]
    write_save_state_checkpoint(net, tmp_path / "ckpt_last.pth", epoch=3)
    loaded = load_official_checkpoint(tmp_path)
    assert isinstance(loaded["best_miou"], np.float64) and loaded["epoch"] == 3
    assert set(loaded) >= {"epoch", "net", "optim", "scheduler", "scaler", "best_miou"}
    assert infer_preset(read_official_checkpoint(tmp_path)) == "nuscenes"


def test_folder_without_checkpoint_is_refused(tmp_path, capsys):
    assert main(["weights", "import", str(tmp_path), "-o", str(tmp_path / "x.safetensors")]) == 1
    assert "ckpt_best.pth or ckpt_last.pth" in capsys.readouterr().err


# --- Fast tests: key mapping, checkpoint reading and refusals on tiny files (no forward pass) ---

# One official key per rule of the key scheme (shared/reference/README.md) and the key of ours it names.
KEY_PAIRS = [
    ("voxel_encoder.pre_norm.weight", "encoder.prenorm.weight"),
    ("voxel_encoder.ffe_layers.2.0.weight", "encoder.mlp.2.linear.weight"),
    ("voxel_encoder.ffe_layers.1.1.running_var", "encoder.mlp.1.norm.running_var"),
    ("voxel_encoder.ffe_layers.3.weight", "encoder.out.weight"),
    ("voxel_encoder.compression_layers.0.bias", "encoder.compress.bias"),
    ("backbone.stem.0.weight", "backbone.pixel_stem.0.conv.weight"),
    ("backbone.stem.6.weight", "backbone.pixel_stem.2.conv.weight"),
    ("backbone.stem.4.running_mean", "backbone.pixel_stem.1.norm.running_mean"),
    ("backbone.stem.7.weight", "backbone.pixel_stem.2.norm.weight"),
    ("backbone.point_stem.0.weight", "backbone.point_stem.linear.weight"),
    ("backbone.point_stem.1.bias", "backbone.point_stem.norm.bias"),
    ("backbone.fusion_stem.0.weight", "backbone.fusion_stem.conv.weight"),
    ("backbone.fusion_stem.1.num_batches_tracked", "backbone.fusion_stem.norm.num_batches_tracked"),
    ("backbone.point_fusion_layers.3.0.weight", "backbone.stages.3.point_update.linear.weight"),
    ("backbone.point_fusion_layers.0.1.bias", "backbone.stages.0.point_update.norm.bias"),
    ("backbone.pixel_fusion_layers.2.0.weight", "backbone.stages.2.fusion.conv.weight"),
    ("backbone.pixel_fusion_layers.1.1.running_var", "backbone.stages.1.fusion.norm.running_var"),
    ("backbone.attention_layers.0.0.weight", "backbone.stages.0.attention.0.conv.weight"),
    ("backbone.attention_layers.1.1.bias", "backbone.stages.1.attention.0.norm.bias"),
    ("backbone.attention_layers.2.3.weight", "backbone.stages.2.attention.1.conv.weight"),
    ("backbone.attention_layers.3.4.running_mean", "backbone.stages.3.attention.1.norm.running_mean"),
    ("backbone.layer1.0.conv_dw.weight", "backbone.stages.0.block.dw.weight"),
    ("backbone.layer2.0.norm1.bias", "backbone.stages.1.block.dw_norm.bias"),
    ("backbone.layer3.0.pointwise.weight", "backbone.stages.2.block.pw.weight"),
    ("backbone.layer4.0.norm2.running_var", "backbone.stages.3.block.pw_norm.running_var"),
    ("backbone.layer1.0.se.1.weight", "backbone.stages.0.block.se.reduce.weight"),
    ("backbone.layer2.0.se.3.bias", "backbone.stages.1.block.se.expand.bias"),
    ("backbone.layer2.0.downsample.0.weight", "backbone.stages.1.block.skip.0.weight"),
    ("backbone.layer4.0.downsample.1.running_mean", "backbone.stages.3.block.skip.1.running_mean"),
    ("backbone.fuse_layer1.0.weight", "backbone.pixel_fuse.0.conv.weight"),
    ("backbone.fuse_layer2.1.bias", "backbone.pixel_fuse.1.norm.bias"),
    ("backbone.point_fuse_layer1.0.weight", "backbone.point_fuse.0.linear.weight"),
    ("backbone.point_fuse_layer2.1.running_var", "backbone.point_fuse.1.norm.running_var"),
    ("decode_head.mlps.3.0.weight", "head.mlps.3.linear.weight"),
    ("decode_head.mlps.0.1.bias", "head.mlps.0.norm.bias"),
    ("decode_head.conv_seg.weight", "head.classifier.weight"),
    ("auxiliary_head.2.conv_seg.bias", "aux_heads.heads.2.bias"),
]


def test_each_rule_maps_its_official_key_onto_our_module():
    ours = HARPNeXt("semantickitti").state_dict()  # nuscenes' has no conv biases in the stages
    for official, expected in KEY_PAIRS:
        assert map_official_key(official) == expected, official
        assert expected in ours, expected


@pytest.mark.parametrize(
    "key",
    [
        "module.decode_head.conv_seg.weight",  # the prefix is network_state's job, not the mapping's
        "decode_head.conv_seg.weight.extra",  # a rule matches the whole key, not a prefix
        "backbone.stem.2.weight",  # the ReLU slot of the stem holds no tensors
        "voxel_encoder.ffe_layers.3.0.weight",
        "backbone.fuse_layer3.0.weight",
        "backbone.attention_layers.0.2.weight",
        "",
    ],
)
def test_keys_outside_the_scheme_do_not_map(key):
    assert map_official_key(key) is None


def _official_layout(shared, name: str) -> dict[str, torch.Tensor]:
    """Our network's initial tensors of preset ``name`` under the official key names."""
    folder, _ = case(shared, name)
    keys = [line.split("\t")[0] for line in (folder / "state_dict_keys.txt").read_text().splitlines() if line]
    official_of = {map_official_key(k): k for k in keys}
    return {official_of[k]: v for k, v in HARPNeXt(name).state_dict().items()}


def test_conversion_keeps_the_tensors_under_our_names(shared):
    official = _official_layout(shared, "semantickitti")
    expected = HARPNeXt("semantickitti").state_dict()
    ours = convert_official_state(official, expected)
    assert set(ours) == set(expected)
    assert ours["head.classifier.weight"] is official["decode_head.conv_seg.weight"]
    assert ours["backbone.stages.1.block.skip.0.weight"] is official["backbone.layer2.0.downsample.0.weight"]


def _mlp_state(indices, width: int = 2) -> dict[str, torch.Tensor]:
    """A tiny official-layout state: one decode-head Linear weight per index."""
    return {f"decode_head.mlps.{i}.0.weight": torch.zeros(width, 3) for i in indices}


def _mlp_expected(indices) -> dict[str, torch.Tensor]:
    return {f"head.mlps.{i}.linear.weight": torch.zeros(2, 3) for i in indices}


def _conversion_error(official, expected) -> str:
    with pytest.raises(WeightsError) as info:
        convert_official_state(official, expected)
    return str(info.value)


def test_conversion_of_a_tiny_state_and_its_refusals():
    expected = _mlp_expected(range(2))
    official = _mlp_state(range(2))
    assert convert_official_state(official, expected) == {
        "head.mlps.0.linear.weight": official["decode_head.mlps.0.0.weight"],
        "head.mlps.1.linear.weight": official["decode_head.mlps.1.0.weight"],
    }
    # a key that maps, but onto nothing of this network, is left over like one that does not map
    official = {**_mlp_state([1]), "decode_head.mlps.2.0.weight": torch.zeros(2, 3), "zz.w": torch.zeros(1)}
    official["decode_head.mlps.1.0.weight"] = torch.zeros(5, 3)
    assert _conversion_error(official, expected) == (
        "official checkpoint does not map onto the network: "
        "2 left over: decode_head.mlps.2.0.weight, zz.w; "
        "1 missing: head.mlps.0.linear.weight; "
        "1 of another shape: head.mlps.1.linear.weight (5, 3) vs (2, 3)"
    )


def test_conversion_lists_at_most_six_keys_and_four_shapes():
    six = [f"extra.{i}" for i in range(6)]
    message = _conversion_error(
        {**_mlp_state(range(2)), **{k: torch.zeros(1) for k in six}}, _mlp_expected(range(2))
    )
    assert message.endswith(f"6 left over: {', '.join(six)}")
    seven = {f"extra.{i}": torch.zeros(1) for i in reversed(range(7))}
    message = _conversion_error({**_mlp_state(range(2)), **seven}, _mlp_expected(range(2)))
    assert message.endswith(f"7 left over: {', '.join(six)} ...")

    missing = [f"head.mlps.{i}.linear.weight" for i in range(7)]
    message = _conversion_error({}, _mlp_expected(range(6)))
    assert message.endswith(f"6 missing: {', '.join(missing[:6])}")
    message = _conversion_error({}, _mlp_expected(reversed(range(7))))
    assert message.endswith(f"7 missing: {', '.join(missing[:6])} ...")

    shapes = ", ".join(f"head.mlps.{i}.linear.weight (4, 3) vs (2, 3)" for i in range(4))
    message = _conversion_error(_mlp_state(range(5), width=4), _mlp_expected(range(5)))
    assert message.endswith(f"5 of another shape: {shapes}")


def test_preset_is_inferred_from_the_tensor_shapes(shared):
    assert infer_preset(_official_layout(shared, "nuscenes")) == "nuscenes"
    assert infer_preset(_official_layout(shared, "semantickitti")) == "semantickitti"
    # no exact fit: the preset with the classifier's number of classes, so the conversion names the rest
    partial = _official_layout(shared, "semantickitti")
    partial.pop("backbone.layer1.0.conv_dw.weight")
    assert infer_preset(partial) == "semantickitti"


@pytest.mark.parametrize(
    ("official", "why"),
    [
        ({}, "no preset fit the checkpoint (no classifier)"),
        ({"decode_head.conv_seg.weight": torch.zeros(7, 64)}, "no preset fit the checkpoint (7 classes)"),
    ],
)
def test_preset_that_cannot_be_told_is_refused(official, why):
    with pytest.raises(WeightsError) as info:
        infer_preset(official)
    assert str(info.value) == f"cannot tell the preset: {why}; pass --preset"


def test_two_presets_that_fit_are_refused(shared, monkeypatch):
    import dataclasses

    from harpnext.presets import NUSCENES, PRESETS

    monkeypatch.setitem(PRESETS, "nuscenes-copy", dataclasses.replace(NUSCENES, name="nuscenes-copy"))
    with pytest.raises(WeightsError) as info:
        infer_preset(_official_layout(shared, "nuscenes"))
    assert str(info.value) == (
        "cannot tell the preset: several presets (nuscenes, nuscenes-copy) fit the checkpoint "
        "(16 classes); pass --preset"
    )


def test_run_folder_prefers_ckpt_best_and_a_file_is_taken_as_it_is(tmp_path):
    torch.save({"net": {"w": torch.zeros(1)}, "epoch": 1}, tmp_path / "ckpt_last.pth")
    torch.save({"net": {"w": torch.ones(1)}, "epoch": 2}, tmp_path / "ckpt_best.pth")
    assert resolve_checkpoint_path(tmp_path) == tmp_path / "ckpt_best.pth"
    assert load_official_checkpoint(tmp_path)["epoch"] == 2
    assert resolve_checkpoint_path(str(tmp_path / "ckpt_last.pth")) == tmp_path / "ckpt_last.pth"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "ckpt_best.pth").mkdir()  # a folder of that name is not a checkpoint
    with pytest.raises(WeightsError) as info:
        resolve_checkpoint_path(tmp_path / "other")
    assert str(info.value) == f"{tmp_path / 'other'}: a folder without ckpt_best.pth or ckpt_last.pth"
    with pytest.raises(WeightsError) as info:
        load_official_checkpoint(tmp_path / "absent.pth")
    assert str(info.value) == f"{tmp_path / 'absent.pth'}: no such file"


NUMPY_SCALARS = [
    np.bool_(True),
    np.int8(-8),
    np.int16(-16),
    np.int32(-32),
    np.int64(-64),
    np.uint8(8),
    np.uint16(16),
    np.uint32(32),
    np.uint64(64),
    np.float16(0.5),
    np.float32(1.5),
    np.float64(60.25),
]


def test_every_numpy_scalar_type_loads_with_its_type_and_value(tmp_path):
    path = tmp_path / "ckpt.pth"
    torch.save({"net": {"w": torch.arange(3.0)}, "counters": NUMPY_SCALARS}, path)
    loaded = load_official_checkpoint(path)
    assert [type(v) for v in loaded["counters"]] == [type(v) for v in NUMPY_SCALARS]
    assert loaded["counters"] == NUMPY_SCALARS
    assert torch.equal(loaded["net"]["w"], torch.arange(3.0))


def test_numpy_1_pickled_scalar_loads(tmp_path):
    """Under numpy 1.x (the authors' training) a scalar pickles as numpy.core.multiarray.scalar."""
    path = tmp_path / "ckpt.pth"
    torch.save({"net": {}, "best_miou": np.float64(60.5)}, path, _use_new_zipfile_serialization=False)
    data = path.read_bytes()
    # the legacy format is plain pickles in sequence (protocol 2: GLOBAL "module\nname\n")
    old = data.replace(b"numpy._core.multiarray\nscalar", b"numpy.core.multiarray\nscalar")
    assert old != data
    path.write_bytes(old)
    loaded = load_official_checkpoint(path)
    assert type(loaded["best_miou"]) is np.float64 and loaded["best_miou"] == 60.5


def test_refusals_are_one_line_naming_what_was_met(tmp_path):
    import pickle

    def refusal(path) -> str:
        with pytest.raises(WeightsError) as info:
            load_official_checkpoint(path)
        return str(info.value)

    path = tmp_path / "boom.pth"
    torch.save({"net": {}, "extra": Boom()}, path)
    assert refusal(path) == (
        f"{path}: refused to unpickle print (only tensors, plain containers and numpy scalars load)"
    )
    path = tmp_path / "complex.pth"
    torch.save({"net": {}, "x": np.complex128(1j)}, path)  # its dtype class is not on the allow-list
    assert refusal(path) == (
        f"{path}: refused to unpickle an object of type numpy.dtypes.Complex128DType"
        " (only tensors and numpy scalars load)"
    )
    path = tmp_path / "protocol4.pth"
    with open(path, "wb") as fh:
        pickle.dump({"net": {}}, fh, protocol=4)
    assert refusal(path) == f"{path}: unsupported pickle content (opcode 149); not a torch.save checkpoint"
    path = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], path)
    assert refusal(path) == f"{path}: holds a list, not a checkpoint dict"


def test_unreadable_files_are_refused_with_the_cause_cut_to_one_line(tmp_path, monkeypatch):
    import pickle

    # a pickle the weights-only unpickler refuses for a reason none of the patterns names
    path = tmp_path / "odd.pth"
    path.write_bytes(
        pickle.PROTO + b"\x02" + pickle.EMPTY_DICT + pickle.EMPTY_DICT + pickle.APPEND + pickle.STOP
    )
    with pytest.raises(WeightsError) as info:
        load_official_checkpoint(path)
    text = str(info.value)
    prefix = f"{path}: not a readable PyTorch checkpoint ("
    assert text.startswith(prefix) and text.endswith(")") and "\n" not in text and "  " not in text
    assert len(text) == len(prefix) + 200 + 1  # torch's message is longer: its first 200 characters

    def corrupt(*args, **kwargs):
        raise RuntimeError("first line\n   second" + " x" * 200)

    monkeypatch.setattr(torch, "load", corrupt)
    with pytest.raises(WeightsError) as info:
        load_official_checkpoint(path)
    cause = ("first line second" + " x" * 200)[:200]
    assert str(info.value) == f"{path}: not a readable PyTorch checkpoint ({cause})"


def test_training_facts_are_numbers_only():
    assert checkpoint_facts({"epoch": np.int64(7), "best_miou": np.float64(60.25)}) == {
        "official_epoch": "7",
        "official_best_miou": "60.25",
    }
    assert checkpoint_facts({"epoch": 3, "best_miou": 0.5, "best_epoch": 2}) == {
        "official_epoch": "3",
        "official_best_miou": "0.5",
    }
    not_numbers = {"epoch": True, "best_miou": "60.0"}
    assert checkpoint_facts(not_numbers) == {} and checkpoint_facts({}) == {}
    # arrays and tensors are not scalars of the training loop, even with one element
    assert checkpoint_facts({"epoch": np.array([7]), "best_miou": torch.tensor(60.0)}) == {}
    assert checkpoint_facts({"epoch": np.array(7)}) == {"official_epoch": "7"}


def test_network_state_finds_the_tensors_and_strips_module_prefix():
    w, b = torch.zeros(2), torch.ones(2)
    assert network_state({"net": {"module.a.w": w, "b": b}}) == {"a.w": w, "b": b}
    assert network_state({"state_dict": {"module.a.w": w}}) == {"a.w": w}
    assert network_state({"a.module.w": w}) == {"a.module.w": w}  # only a leading prefix is DataParallel's
    # 'net' wins over 'state_dict'; a 'net' that is not a dict is not the network
    assert network_state({"net": {"n": w}, "state_dict": {"s": b}}) == {"n": w}
    assert network_state({"net": None, "state_dict": {"s": b}}) == {"s": b}


@pytest.mark.parametrize(
    "checkpoint",
    [{}, {"net": {}}, {"net": {"w": torch.zeros(1), "step": 3}}, {"epoch": 7, "net": "weights"}],
)
def test_network_state_refuses_what_holds_no_network(checkpoint):
    with pytest.raises(WeightsError) as info:
        network_state(checkpoint, "run/ckpt.pth")
    assert str(info.value) == (
        "run/ckpt.pth: no network state found (expected a dict with 'net' or a state dict)"
    )


def test_exact_fit_wins_over_a_preset_with_as_many_classes(shared, monkeypatch):
    """The class count only decides when nothing fits exactly."""
    import dataclasses

    from harpnext.presets import PRESETS, SEMANTICKITTI

    kitti16 = dataclasses.replace(SEMANTICKITTI, name="kitti16", num_classes=16)
    monkeypatch.setitem(PRESETS, "kitti16", kitti16)
    assert infer_preset(_official_layout(shared, "nuscenes")) == "nuscenes"


def test_checkpoint_without_network_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "ckpt_best.pth"
    torch.save({"epoch": 7, "optim": {"state": {}}}, path)
    with pytest.raises(WeightsError) as info:
        read_official_checkpoint(tmp_path)
    assert str(info.value) == (
        f"{tmp_path}: no network state found (expected a dict with 'net' or a state dict)"
    )


def test_tensors_saved_on_a_gpu_load_on_the_cpu(tmp_path):
    """The authors train on GPUs: their checkpoints' storages are tagged cuda:0."""
    path = tmp_path / "ckpt.pth"
    torch.save({"net": {"w": torch.arange(3.0)}}, path, _use_new_zipfile_serialization=False)
    data = path.read_bytes()
    # the legacy format names each storage's device in the pickle (protocol 2 BINUNICODE "cpu")
    gpu = data.replace(b"X\x03\x00\x00\x00cpu", b"X\x06\x00\x00\x00cuda:0")
    assert gpu != data
    path.write_bytes(gpu)
    w = read_official_checkpoint(path)["w"]
    assert w.device == torch.device("cpu") and torch.equal(w, torch.arange(3.0))


def test_network_state_names_a_checkpoint_without_path():
    with pytest.raises(WeightsError) as info:
        network_state({"epoch": 1})
    assert str(info.value).startswith("checkpoint: no network state found")


def test_other_unpickling_refusal_is_reported_whitespace_collapsed(tmp_path, monkeypatch):
    import pickle

    def refuse(*args, **kwargs):
        raise pickle.UnpicklingError("odd\n   content  here")

    monkeypatch.setattr(torch, "load", refuse)
    path = tmp_path / "ckpt.pth"
    path.write_bytes(b"")
    with pytest.raises(WeightsError) as info:
        load_official_checkpoint(path)
    assert str(info.value) == f"{path}: not a readable PyTorch checkpoint (odd content here)"
