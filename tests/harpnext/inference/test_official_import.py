"""Proof that we implement HARP-NeXt: the official code's numbers, reproduced from its checkpoint.

Uses ../shared/reference (skipped cleanly where it is absent).
"""

import numpy as np
import pytest
import torch

from harpnext import HARPNeXt, Segmenter, get_preset
from harpnext.inference.official_import import (
    convert_official_state,
    map_official_key,
    read_official_checkpoint,
)
from harpnext.model.preprocess import preprocess
from harpnext.model.projection import spherical_projection
from pipeline.cli import main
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


def test_cli_import_then_segment(shared, tmp_path):
    folder, data = case(shared, "nuscenes")
    ckpt = torch.load(folder / "official_state_dict.pt", weights_only=True)
    prefixed = tmp_path / "ddp.pth"
    torch.save({"net": {f"module.{k}": v for k, v in ckpt["net"].items()}, "epoch": 3}, prefixed)
    out = tmp_path / "ours.safetensors"
    assert main(["weights", "import", str(prefixed), "-o", str(out)]) == 0
    seg = Segmenter.from_weights(out, device="cpu")
    assert seg.preset.name == "nuscenes"
    logits = seg.logits(data["points"])
    assert np.abs(logits - data["logits"]).max() <= 1e-4 * np.abs(data["logits"]).max()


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


def test_import_refuses_pickled_objects(tmp_path):
    import pickle

    path = tmp_path / "evil.pth"

    class Boom:
        def __reduce__(self):
            return (print, ("executed",))

    with open(path, "wb") as fh:
        pickle.dump({"net": Boom()}, fh)
    from harpnext.errors import WeightsError

    with pytest.raises(WeightsError):
        read_official_checkpoint(path)
