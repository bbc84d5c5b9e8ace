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


def read_official_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """The network state of an official checkpoint, loaded without unpickling arbitrary objects."""
    try:
        obj = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise WeightsError(f"{path}: no such file") from None
    except Exception as exc:  # noqa: BLE001 - torch.load raises many types for corrupt or forbidden pickles
        raise WeightsError(
            f"{path}: not a readable PyTorch checkpoint ({' '.join(str(exc).split())[:200]})"
        ) from None
    if isinstance(obj, dict) and isinstance(obj.get("net"), dict):
        obj = obj["net"]
    elif isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightsError(f"{path}: no network state found (expected a dict with 'net' or a state dict)")
    return {(k[len("module.") :] if k.startswith("module.") else k): v for k, v in obj.items()}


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
