"""Proof that we implement HARP-NeXt: the official code's numbers, reproduced from its checkpoint.

Uses ../shared/reference (skipped cleanly where it is absent).
"""

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, Segmenter, get_preset
from harpnext.errors import WeightsError
from harpnext.inference.official_import import (
    convert_official_state,
    infer_preset,
    load_official_checkpoint,
    map_official_key,
    read_official_checkpoint,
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
