"""Import of the authors' training checkpoints (``.pth``) into our module layout.

The official key scheme is described in shared/reference/README.md; each rule below maps one
family of official keys onto our modules. A checkpoint must map completely, both ways.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from harpnext.errors import WeightsError

# (official regex, our template). Groups are substituted in order; "{s}" is the stage index minus one.
_RULES: list[tuple[str, str]] = [
    (r"voxel_encoder\.pre_norm\.(\w+)", "encoder.prenorm.{0}"),
    (r"voxel_encoder\.ffe_layers\.([012])\.0\.(\w+)", "encoder.mlp.{0}.linear.{1}"),
    (r"voxel_encoder\.ffe_layers\.([012])\.1\.(\w+)", "encoder.mlp.{0}.norm.{1}"),
    (r"voxel_encoder\.ffe_layers\.3\.(\w+)", "encoder.out.{0}"),
    (r"voxel_encoder\.compression_layers\.0\.(\w+)", "encoder.compress.{0}"),
    (r"backbone\.stem\.(0|3|6)\.(\w+)", "backbone.pixel_stem.{stem}.conv.{1}"),
    (r"backbone\.stem\.(1|4|7)\.(\w+)", "backbone.pixel_stem.{stem}.norm.{1}"),
    (r"backbone\.point_stem\.0\.(\w+)", "backbone.point_stem.linear.{0}"),
    (r"backbone\.point_stem\.1\.(\w+)", "backbone.point_stem.norm.{0}"),
    (r"backbone\.fusion_stem\.0\.(\w+)", "backbone.fusion_stem.conv.{0}"),
    (r"backbone\.fusion_stem\.1\.(\w+)", "backbone.fusion_stem.norm.{0}"),
    (
        r"backbone\.point_fusion_layers\.(\d)\.0\.(\w+)",
        "backbone.stages.{0}.point_update.linear.{1}",
    ),
    (r"backbone\.point_fusion_layers\.(\d)\.1\.(\w+)", "backbone.stages.{0}.point_update.norm.{1}"),
    (r"backbone\.pixel_fusion_layers\.(\d)\.0\.(\w+)", "backbone.stages.{0}.fusion.conv.{1}"),
    (r"backbone\.pixel_fusion_layers\.(\d)\.1\.(\w+)", "backbone.stages.{0}.fusion.norm.{1}"),
    (r"backbone\.attention_layers\.(\d)\.0\.(\w+)", "backbone.stages.{0}.attention.0.conv.{1}"),
    (r"backbone\.attention_layers\.(\d)\.1\.(\w+)", "backbone.stages.{0}.attention.0.norm.{1}"),
    (r"backbone\.attention_layers\.(\d)\.3\.(\w+)", "backbone.stages.{0}.attention.1.conv.{1}"),
    (r"backbone\.attention_layers\.(\d)\.4\.(\w+)", "backbone.stages.{0}.attention.1.norm.{1}"),
    (r"backbone\.layer(\d)\.0\.conv_dw\.(\w+)", "backbone.stages.{s}.block.dw.{1}"),
    (r"backbone\.layer(\d)\.0\.norm1\.(\w+)", "backbone.stages.{s}.block.dw_norm.{1}"),
    (r"backbone\.layer(\d)\.0\.pointwise\.(\w+)", "backbone.stages.{s}.block.pw.{1}"),
    (r"backbone\.layer(\d)\.0\.norm2\.(\w+)", "backbone.stages.{s}.block.pw_norm.{1}"),
    (r"backbone\.layer(\d)\.0\.se\.1\.(\w+)", "backbone.stages.{s}.block.se.reduce.{1}"),
    (r"backbone\.layer(\d)\.0\.se\.3\.(\w+)", "backbone.stages.{s}.block.se.expand.{1}"),
    (
        r"backbone\.layer(\d)\.0\.downsample\.([01])\.(\w+)",
        "backbone.stages.{s}.block.skip.{1}.{2}",
    ),
    (r"backbone\.fuse_layer([12])\.0\.(\w+)", "backbone.pixel_fuse.{n}.conv.{1}"),
    (r"backbone\.fuse_layer([12])\.1\.(\w+)", "backbone.pixel_fuse.{n}.norm.{1}"),
    (r"backbone\.point_fuse_layer([12])\.0\.(\w+)", "backbone.point_fuse.{n}.linear.{1}"),
    (r"backbone\.point_fuse_layer([12])\.1\.(\w+)", "backbone.point_fuse.{n}.norm.{1}"),
    (r"decode_head\.mlps\.(\d)\.0\.(\w+)", "head.mlps.{0}.linear.{1}"),
    (r"decode_head\.mlps\.(\d)\.1\.(\w+)", "head.mlps.{0}.norm.{1}"),
    (r"decode_head\.conv_seg\.(\w+)", "head.classifier.{0}"),
    (r"auxiliary_head\.(\d)\.conv_seg\.(\w+)", "aux_heads.heads.{0}.{1}"),
]
_COMPILED = [(re.compile(pattern + r"$"), template) for pattern, template in _RULES]


def map_official_key(key: str) -> str | None:
    """Our key for one official key, or None if no rule matches."""
    for pattern, template in _COMPILED:
        m = pattern.match(key)
        if m:
            g = m.groups()
            first = int(g[0]) if g[0].isdigit() else 0
            return template.format(*g, stem=first // 3, s=first - 1, n=first - 1)
    return None


# What the authors' ``save_state`` file holds besides tensors and plain containers: numpy scalars
# (``best_miou = 100 * np.nanmean(ious)`` is a numpy.float64; counters may be numpy ints). A numpy
# scalar pickles as ``numpy.core.multiarray.scalar(dtype, bytes)`` (``numpy._core`` under numpy 2)
# with the dtype rebuilt by ``numpy.dtype`` and its concrete class. Nothing else is allowed.
_NUMPY_SCALAR_TYPES = (
    "Bool",
    "Int8",
    "Int16",
    "Int32",
    "Int64",
    "UInt8",
    "UInt16",
    "UInt32",
    "UInt64",
    "Float16",
    "Float32",
    "Float64",
)
CHECKPOINT_NAMES = ("ckpt_best.pth", "ckpt_last.pth")


def _allowed_globals() -> list:
    """The exact allow-list for torch.load(weights_only=True): numpy scalar reconstruction only."""
    import numpy as np

    try:
        from numpy._core.multiarray import scalar  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import scalar  # type: ignore[no-redef]
    allowed: list = [
        (scalar, "numpy.core.multiarray.scalar"),
        (scalar, "numpy._core.multiarray.scalar"),
        np.dtype,
    ]
    for name in _NUMPY_SCALAR_TYPES:
        cls = getattr(np.dtypes, f"{name}DType", None)
        if cls is not None:
            allowed.append(cls)
    return allowed


_GLOBAL = re.compile(r"Unsupported global: GLOBAL (\S+)")
_BUILD = re.compile(r"Can only build .*?but got <class '([^']+)'>")
_OPERAND = re.compile(r"Unsupported operand (\d+)")


def _refusal(exc: BaseException) -> str:
    """One line saying what the weights-only unpickler met, parsed from its long message."""
    text = str(exc)
    m = _GLOBAL.search(text)
    if m:
        return f"refused to unpickle {m.group(1)} (only tensors, plain containers and numpy scalars load)"
    m = _BUILD.search(text)
    if m:
        return f"refused to unpickle an object of type {m.group(1)} (only tensors and numpy scalars load)"
    m = _OPERAND.search(text)
    if m:
        return f"unsupported pickle content (opcode {m.group(1)}); not a torch.save checkpoint"
    return "not a readable PyTorch checkpoint (" + " ".join(text.split())[:200] + ")"


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file, or the authors' run folder: its ckpt_best.pth, else its ckpt_last.pth."""
    path = Path(path)
    if path.is_dir():
        for name in CHECKPOINT_NAMES:
            if (path / name).is_file():
                return path / name
        raise WeightsError(f"{path}: a folder without {' or '.join(CHECKPOINT_NAMES)}")
    if not path.exists():
        raise WeightsError(f"{path}: no such file")
    return path


def _plain(value: object) -> object:
    """A numpy scalar as the Python number it holds; anything else unchanged."""
    item = getattr(value, "item", None)
    if item is not None and not isinstance(value, torch.Tensor) and getattr(value, "shape", None) == ():
        return item()
    return value


def load_official_checkpoint(path: str | Path) -> dict:
    """The whole official checkpoint (``save_state`` layout or a bare state dict), loaded safely.

    ``torch.load(weights_only=True)`` with the numpy-scalar allow-list above and nothing more:
    optimizer (AdamW), scheduler (LambdaLR) and GradScaler states are plain dicts of tensors and
    numbers. Anything else is refused with a one-line WeightsError naming the type found.
    """
    import pickle
    import warnings

    path = resolve_checkpoint_path(path)
    try:
        with torch.serialization.safe_globals(_allowed_globals()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pickle-protocol notices; the refusal itself is an exception
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise WeightsError(f"{path}: {_refusal(exc)}") from None
    except Exception as exc:  # noqa: BLE001 - torch.load raises any type on a corrupt or truncated file
        raise WeightsError(
            f"{path}: not a readable PyTorch checkpoint ({' '.join(str(exc).split())[:200]})"
        ) from None
    if not isinstance(obj, dict):
        raise WeightsError(f"{path}: holds a {type(obj).__name__}, not a checkpoint dict")
    return obj


def checkpoint_facts(checkpoint: dict) -> dict[str, str]:
    """The training facts worth keeping in our metadata (epoch, best_miou), as strings."""
    facts = {}
    for key in ("epoch", "best_miou"):
        value = _plain(checkpoint.get(key))
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            facts[f"official_{key}"] = str(value)
    return facts


def network_state(checkpoint: dict, path: str | Path = "checkpoint") -> dict[str, torch.Tensor]:
    """The network tensors of a loaded checkpoint (``net`` or ``state_dict``), ``module.`` stripped."""
    obj = checkpoint
    if isinstance(obj.get("net"), dict):
        obj = obj["net"]
    elif isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightsError(f"{path}: no network state found (expected a dict with 'net' or a state dict)")
    return {(k[len("module.") :] if k.startswith("module.") else k): v for k, v in obj.items()}


def read_official_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """The network state of an official checkpoint file or run folder, without unpickling objects."""
    return network_state(load_official_checkpoint(path), path)


def infer_preset(official: dict[str, torch.Tensor]) -> str:
    """The one preset whose network every official tensor fits by name and shape.

    Failing an exact fit, the preset with the classifier's number of classes, so that the caller's
    conversion reports the keys that do not map.
    """
    from harpnext.model.network import HARPNeXt
    from harpnext.presets import PRESETS

    fits = []
    for name in PRESETS:
        expected = HARPNeXt(name).state_dict()
        try:
            convert_official_state(official, expected)
        except WeightsError:
            continue
        fits.append(name)
    width = official.get("decode_head.conv_seg.weight")
    if not fits and isinstance(width, torch.Tensor):
        # Nothing fits exactly: take the preset with this many classes, so that the key-by-key
        # comparison that follows names what is missing or left over.
        fits = [name for name, preset in PRESETS.items() if preset.num_classes == width.shape[0]]
    if len(fits) != 1:
        classes = f"{width.shape[0]} classes" if isinstance(width, torch.Tensor) else "no classifier"
        which = "no preset" if not fits else f"several presets ({', '.join(fits)})"
        raise WeightsError(f"cannot tell the preset: {which} fit the checkpoint ({classes}); pass --preset")
    return fits[0]


def convert_official_state(
    official: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """Rename an official state dict to ours; refuse anything that does not map completely."""
    ours: dict[str, torch.Tensor] = {}
    unmapped = []
    for key, value in official.items():
        target = map_official_key(key)
        if target is None or target not in expected:
            unmapped.append(key)
        else:
            ours[target] = value
    missing = sorted(k for k in expected if k not in ours)
    problems = []
    if unmapped:
        problems.append(
            f"{len(unmapped)} left over: {', '.join(sorted(unmapped)[:6])}"
            + (" ..." if len(unmapped) > 6 else "")
        )
    if missing:
        problems.append(
            f"{len(missing)} missing: {', '.join(missing[:6])}" + (" ..." if len(missing) > 6 else "")
        )
    bad_shapes = [
        f"{k} {tuple(v.shape)} vs {tuple(expected[k].shape)}"
        for k, v in ours.items()
        if tuple(v.shape) != tuple(expected[k].shape)
    ]
    if bad_shapes:
        problems.append(f"{len(bad_shapes)} of another shape: {', '.join(bad_shapes[:4])}")
    if problems:
        raise WeightsError("official checkpoint does not map onto the network: " + "; ".join(problems))
    return ours
