"""harpnext: the HARP-NeXt LiDAR semantic segmentation model library (no log I/O here).

The torch-backed names are imported on first use, so that light users (the CLI's help, the schema
readers) do not pay for importing torch.
"""
from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from .config import NUSCENES, PRESETS, SEMANTICKITTI, Preset, get_preset
from .version import __version__

_LAZY = {
    "HARPNeXt": "harpnext.model",
    "count_parameters": "harpnext.model",
    "Segmenter": "harpnext.segmenter",
    "Prediction": "harpnext.segmenter",
}

if TYPE_CHECKING:
    from .model import HARPNeXt, count_parameters
    from .segmenter import Prediction, Segmenter


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'harpnext' has no attribute {name!r}")


__all__ = ["HARPNeXt", "NUSCENES", "PRESETS", "Prediction", "Preset", "SEMANTICKITTI", "Segmenter",
           "count_parameters", "get_preset", "__version__"]
