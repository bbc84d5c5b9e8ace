"""harpnext: the HARP-NeXt LiDAR semantic segmentation model library (no log I/O here).

The torch-backed names are imported on first use, so that light users (the CLI's help, the schema
readers) do not pay for importing torch.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from harpnext.presets import NUSCENES, PRESETS, SEMANTICKITTI, Preset, get_preset
from harpnext.version import __version__

_LAZY = {
    "HARPNeXt": "harpnext.model.network",
    "count_parameters": "harpnext.model.network",
    "Segmenter": "harpnext.inference.segmenter",
    "Prediction": "harpnext.inference.segmenter",
}

if TYPE_CHECKING:
    from harpnext.inference.segmenter import Prediction, Segmenter
    from harpnext.model.network import HARPNeXt, count_parameters


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'harpnext' has no attribute {name!r}")


__all__ = [
    "NUSCENES",
    "PRESETS",
    "SEMANTICKITTI",
    "HARPNeXt",
    "Prediction",
    "Preset",
    "Segmenter",
    "__version__",
    "count_parameters",
    "get_preset",
]
