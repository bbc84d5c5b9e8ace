"""What a log holds (``harpnext info``) and which preset fits its sensor.

``inspection`` makes the one streaming pass over a log; ``geometry`` reads beams and field of view
off a scan; ``preset_advice`` turns those figures into a preset and a fit warning.
"""

from pipeline.info.geometry import beams_from_scan_order, elevation_deg, estimate_beams
from pipeline.info.inspection import ANALYSED_SCANS, format_info, inspect_log
from pipeline.info.preset_advice import best_preset, cloud_fit_warning, fit_warning, measure

__all__ = [
    "ANALYSED_SCANS",
    "beams_from_scan_order",
    "best_preset",
    "cloud_fit_warning",
    "elevation_deg",
    "estimate_beams",
    "fit_warning",
    "format_info",
    "inspect_log",
    "measure",
]
