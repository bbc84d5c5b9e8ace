"""harpnext: the HARP-NeXt LiDAR semantic segmentation model library (no log I/O here)."""
from .config import NUSCENES, PRESETS, SEMANTICKITTI, Preset, get_preset
from .model import HARPNeXt, count_parameters
from .segmenter import Prediction, Segmenter
from .version import __version__

__all__ = ["HARPNeXt", "NUSCENES", "PRESETS", "Prediction", "Preset", "SEMANTICKITTI", "Segmenter",
           "count_parameters", "get_preset", "__version__"]
