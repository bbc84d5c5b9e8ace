"""Our weights file: safetensors tensors plus metadata naming the preset, classes and format version.

The metadata also holds the whole preset the network was built with (``preset_config``, every field
of ``Preset.to_dict``), so a network trained on a preset of its own (another range image size,
other channel widths) is rebuilt as it was trained (``file_preset``, ``network_from_weights``).

Loading never unpickles anything. A file of another preset, of other shapes, or not ours at all is
refused with a message that says what is wrong.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

if TYPE_CHECKING:
    from harpnext.model.network import HARPNeXt

from harpnext.atomic import atomic_target
from harpnext.data.labelsets import get_labelset
from harpnext.errors import WeightsError
from harpnext.presets import Preset, get_preset
from harpnext.version import __version__

FORMAT = "harpnext-weights"
FORMAT_VERSION = 1
DEMO_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "demo-nuscenes.safetensors"


def demo_weights() -> Path:
    """The bundled demo weights (nuScenes preset); ``WeightsError`` if this install has none."""
    if not DEMO_WEIGHTS.is_file():
        raise WeightsError("no bundled demo weights in this install; pass a weights file")
    return DEMO_WEIGHTS


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def save_weights(
    model: nn.Module | dict[str, torch.Tensor],
    path: str | Path,
    preset: Preset | str,
    extra_metadata: dict[str, str] | None = None,
    dtype: torch.dtype = torch.float32,
) -> Path:
    """Write a state dict (or a model's) as our safetensors file, atomically.

    ``dtype=torch.float16`` halves the file; loading casts back to float32.
    """
    from safetensors.torch import save_file

    preset = get_preset(preset)
    state = model.state_dict() if isinstance(model, nn.Module) else model
    tensors = {}
    for key, value in state.items():
        value = value.detach().cpu()
        if value.is_floating_point():
            value = value.to(dtype)
        tensors[key] = value.contiguous()
    labelset = get_labelset(preset.labelset)
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "preset": preset.name,
        "preset_config": json.dumps(preset.to_dict(), sort_keys=True),
        "labelset": labelset.name,
        "class_names": json.dumps(list(labelset.class_names)),
        "num_classes": str(preset.num_classes),
        "harpnext_version": __version__,
        "dtype": str(dtype).replace("torch.", ""),
    }
    meta.update({str(k): str(v) for k, v in (extra_metadata or {}).items()})
    path = Path(path)
    with atomic_target(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
    return path


def read_metadata(path: str | Path) -> dict[str, str]:
    """The metadata of a weights file, checked to be ours."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), framework="pt") as fh:
            meta = dict(fh.metadata() or {})
    except Exception as exc:  # noqa: BLE001 - safetensors raises bare errors for any malformed header
        hint = (
            " (an official .pth checkpoint? convert it with `harpnext weights import`)"
            if path.suffix in (".pth", ".pt")
            else ""
        )
        raise WeightsError(
            f"{path}: not a safetensors weights file{hint}: {' '.join(str(exc).split())[:160]}"
        ) from None
    if meta.get("format") != FORMAT:
        raise WeightsError(f"{path}: a safetensors file, but not harpnext weights (no '{FORMAT}' metadata)")
    if int(meta.get("format_version", "0")) > FORMAT_VERSION:
        raise WeightsError(
            f"{path}: weights format version {meta.get('format_version')} is newer than this "
            f"harpnext understands ({FORMAT_VERSION}); upgrade harpnext"
        )
    if meta.get("preset") not in ("nuscenes", "semantickitti"):
        raise WeightsError(f"{path}: unknown preset {meta.get('preset')!r} in metadata")
    return meta


def load_weights(
    path: str | Path, preset: Preset | str | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Read our weights file -> (float32 state dict, metadata); refuse a preset mismatch."""
    from safetensors.torch import load_file

    meta = read_metadata(path)
    if preset is not None and get_preset(preset).name != meta["preset"]:
        raise WeightsError(
            f"{path}: weights are for preset '{meta['preset']}', not '{get_preset(preset).name}'",
            hint=f"pass --preset {meta['preset']} (what the weights file records), or leave --preset out",
        )
    try:
        state = load_file(str(path), device="cpu")
    except Exception as exc:  # noqa: BLE001 - safetensors raises bare errors for corrupt tensor data
        raise WeightsError(f"{path}: corrupt weights file: {' '.join(str(exc).split())[:160]}") from None
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()}
    return state, meta


def file_preset(meta: dict[str, str], source: str | Path = "weights") -> Preset:
    """The preset a weights file's network was built with: its ``preset_config`` when it has one,
    else the built-in preset it names; ``WeightsError`` for a config that is not a valid preset."""
    config = meta.get("preset_config")
    if config is None:
        return get_preset(meta["preset"])
    try:
        data = json.loads(config)
    except ValueError:
        raise WeightsError(f"{source}: preset_config metadata is not JSON") from None
    try:
        preset = Preset.from_dict(data)
    except WeightsError as exc:
        raise WeightsError(f"{source}: {exc}") from None
    if preset.name != meta["preset"]:
        raise WeightsError(f"{source}: preset_config is for {preset.name!r}, the file for {meta['preset']!r}")
    return preset


def network_from_weights(
    path: str | Path, preset: Preset | str | None = None
) -> tuple[HARPNeXt, dict[str, str]]:
    """The network of our weights file, built with the file's own preset (``file_preset``) and
    loaded -> (network, metadata); ``preset``, when given, must be the one the file names."""
    from harpnext.model.network import HARPNeXt

    state, meta = load_weights(path, preset)
    model = HARPNeXt(file_preset(meta, path))
    check_state_fits(state, model, str(path))
    model.load_state_dict(state)
    return model, meta


def check_state_fits(state: dict[str, torch.Tensor], model: nn.Module, source: str = "weights") -> None:
    """Raise WeightsError naming missing, unexpected and mis-shaped keys."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    shapes = [
        f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing ({', '.join(missing[:4])})")
    if extra:
        problems.append(f"{len(extra)} unexpected ({', '.join(extra[:4])})")
    if shapes:
        problems.append(f"{len(shapes)} of another shape ({', '.join(shapes[:3])})")
    if problems:
        raise WeightsError(f"{source} do not fit the network: " + "; ".join(problems))


def load_into(model: nn.Module, path: str | Path) -> dict[str, str]:
    """Load our weights file into ``model`` (whose preset must match); returns the metadata."""
    preset = getattr(model, "preset", None)
    state, meta = load_weights(path, preset)
    check_state_fits(state, model, str(path))
    model.load_state_dict(state)
    return meta
