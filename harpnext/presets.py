"""Presets: every number that differs between the nuScenes and SemanticKITTI networks.

A preset is a plain frozen dataclass; there is no config indirection.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from harpnext.errors import UnknownNameError, WeightsError

# fields that may be 0 (every other int, and every entry of a tuple, is a size: at least 1)
_MAY_BE_ZERO = ("dw_padding", "expected_params", "ignore_index")


@dataclass(frozen=True)
class Preset:
    """One HARP-NeXt configuration (values from the official implementation)."""

    name: str
    labelset: str
    num_classes: int
    height: int  # range image rows
    width: int  # range image columns
    fov_up_deg: float
    fov_down_deg: float
    dw_kernel: int  # depthwise kernel of the Conv-SE-NeXt blocks
    dw_padding: int  # the official config's "dilation" value, used as padding
    block_bias: bool  # bias on the depthwise and pointwise convs
    fusion_align_corners: bool  # bilinear resize in the per-stage multi-scale fusion
    interp_width: int  # grid width of the range-interpolation augmentation
    intensity_max: float  # intensity scale the preset is trained on (0..intensity_max)
    expected_params: int  # trainable parameters of the official network
    strides: tuple[int, ...] = (1, 2, 2, 2)
    channels: int = 128
    encoder_channels: tuple[int, ...] = (64, 128, 256, 256)
    pixel_channels: int = 16
    stem_channels: tuple[int, ...] = (64, 128, 128)
    head_channels: tuple[int, ...] = (128, 256, 128, 64)
    se_reduction: int = 16
    bn_eps: float = 1e-3  # eps and momentum of every BatchNorm of the network (HARPNeXt applies them)
    bn_momentum: float = 0.01
    ignore_index: int = 255
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def fov_up(self) -> float:
        """Upward field of view in radians."""
        return self.fov_up_deg / 180.0 * math.pi

    @property
    def fov_down(self) -> float:
        return self.fov_down_deg / 180.0 * math.pi

    @property
    def fov(self) -> float:
        """Total vertical field of view in radians."""
        return abs(self.fov_up) + abs(self.fov_down)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("extra")
        return d

    @classmethod
    def from_dict(cls, data: Any) -> Preset:
        """The preset of :meth:`to_dict` (JSON lists read as tuples), checked field by field.

        ``data["name"]`` names the built-in preset it derives from; a field it lacks (a file written
        before that field existed) keeps that preset's value. An unknown field, a value of another
        type, a non-positive size or a tuple of another length raises a one-line ``WeightsError``.
        """
        if not isinstance(data, dict) or data.get("name") not in PRESETS:
            name = data.get("name") if isinstance(data, dict) else None
            raise WeightsError(
                f"preset config names no known preset ({name!r}); expected one of {', '.join(PRESETS)}"
            )
        base = PRESETS[data["name"]]
        known = {f.name for f in fields(cls)} - {"extra"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise WeightsError(f"preset config has unknown field(s): {', '.join(unknown)}")
        values = {key: _checked_value(key, value, getattr(base, key)) for key, value in data.items()}
        preset = replace(base, **values)
        _check_labelset(preset)
        return preset


NUSCENES = Preset(
    name="nuscenes",
    labelset="nuscenes16",
    num_classes=16,
    height=32,
    width=480,
    fov_up_deg=10.0,
    fov_down_deg=-30.0,
    dw_kernel=3,
    dw_padding=1,
    block_bias=False,
    fusion_align_corners=False,
    interp_width=1920,
    intensity_max=255.0,
    expected_params=5_381_392,
)

SEMANTICKITTI = Preset(
    name="semantickitti",
    labelset="semantickitti19",
    num_classes=19,
    height=64,
    width=512,
    fov_up_deg=3.0,
    fov_down_deg=-25.0,
    dw_kernel=7,
    dw_padding=3,
    block_bias=True,
    fusion_align_corners=True,
    interp_width=2048,
    intensity_max=1.0,
    expected_params=5_404_639,
)

PRESETS: dict[str, Preset] = {p.name: p for p in (NUSCENES, SEMANTICKITTI)}


def _checked_value(key: str, value: Any, default: Any) -> Any:
    """``value`` for field ``key`` as the type of the built-in ``default``; ``WeightsError`` if it is not."""
    least = 0 if key in _MAY_BE_ZERO else 1

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and v >= least

    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = is_int(value)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        value = float(value) if ok else value
    elif isinstance(default, tuple):
        ok = isinstance(value, (list, tuple)) and len(value) == len(default) and all(map(is_int, value))
        value = tuple(value) if ok else value
    else:
        ok = isinstance(value, type(default)) and bool(value)
    if not ok:
        raise WeightsError(f"preset config field {key!r} is {value!r}, not a valid {type(default).__name__}")
    return value


def _check_labelset(preset: Preset) -> None:
    """The preset's label set exists and has ``num_classes`` classes."""
    from harpnext.data.labelsets import get_labelset

    try:
        names = get_labelset(preset.labelset).class_names
    except UnknownNameError:
        raise WeightsError(f"preset config names an unknown label set {preset.labelset!r}") from None
    if len(names) != preset.num_classes:
        raise WeightsError(
            f"preset config has {preset.num_classes} classes, label set {preset.labelset!r} {len(names)}"
        )


def get_preset(name: str | Preset) -> Preset:
    """Look a preset up by name; a Preset passes through."""
    if isinstance(name, Preset):
        return name
    try:
        return PRESETS[name]
    except KeyError:
        raise UnknownNameError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}") from None
