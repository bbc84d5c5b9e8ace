"""Which preset fits a sensor, from its vertical field of view and beam count, and when it does not.

The range image has ``preset.height`` rows spread over the preset's vertical FOV: a sensor with a
much wider FOV loses the points outside it, one with a narrower FOV or far fewer beams leaves rows
empty. The FOV decides the choice; the beam count (log ratio to the rows) breaks near-ties, since
beam estimates from unorganised clouds are the less reliable figure.

Beam count, best source first: a ``ring`` field, the height of an organised cloud, the number of
azimuth turns the stored point order sweeps (KITTI ``.bin`` files store the scan laser by laser),
and last the elevation histogram.
"""

from __future__ import annotations

import math

import numpy as np

from harpnext.presets import PRESETS, Preset
from pipeline.info.geometry import beams_from_scan_order, elevation_deg, estimate_beams
from pipeline.pointcloud import Cloud

#: a sensor whose FOV edge is this far (degrees) from the preset's, or whose beams are outside
#: this ratio of the range-image rows, gets a warning from ``harpnext label``
FOV_TOLERANCE_DEG = 5.0
BEAM_RATIO = (0.5, 2.0)
_BEAM_WEIGHT = 0.25


def preset_score(preset: Preset, beams: int | None, fov_up: float, fov_down: float) -> float:
    """Lower is better: FOV edge error relative to the preset's FOV, plus the beam/row log ratio."""
    span = preset.fov_up_deg - preset.fov_down_deg
    score = (abs(fov_up - preset.fov_up_deg) + abs(fov_down - preset.fov_down_deg)) / span
    if beams:
        score += _BEAM_WEIGHT * abs(math.log2(beams / preset.height))
    return score


def best_preset(beams: int | None, fov_up: float | None, fov_down: float | None) -> str | None:
    """The preset whose vertical FOV (first) and range-image rows (second) fit the sensor best."""
    if fov_up is None or fov_down is None:
        return None
    return min(PRESETS.values(), key=lambda p: preset_score(p, beams, fov_up, fov_down)).name


def fit_warning(
    preset: Preset, beams: int | None, fov_up: float | None, fov_down: float | None
) -> str | None:
    """A sentence saying how the sensor misfits ``preset``, or None when it fits."""
    problems = []
    if (
        fov_up is not None
        and fov_down is not None
        and (
            abs(fov_up - preset.fov_up_deg) > FOV_TOLERANCE_DEG
            or abs(fov_down - preset.fov_down_deg) > FOV_TOLERANCE_DEG
        )
    ):
        problems.append(
            f"vertical FOV {fov_up:+.1f} / {fov_down:+.1f} deg vs the preset's "
            f"{preset.fov_up_deg:+.0f} / {preset.fov_down_deg:+.0f}"
        )
    if beams and not BEAM_RATIO[0] <= beams / preset.height <= BEAM_RATIO[1]:
        problems.append(f"{beams} beams vs {preset.height} range-image rows")
    if not problems:
        return None
    better = best_preset(beams, fov_up, fov_down)
    hint = f"; preset {better} fits better" if better and better != preset.name else ""
    return f"the sensor does not fit preset {preset.name}: {', '.join(problems)}{hint}"


def ring_count(ring: np.ndarray) -> int:
    """Beams from a driver's ring field: the span of ring numbers, so that a laser with no return in
    this scan (blocked, or out of range all round) still counts; the distinct values where the span
    is implausible (a field of other ids, under half of it used)."""
    values = np.unique(ring)
    span = int(values[-1]) - int(values[0]) + 1
    return span if values.size * 2 >= span else int(values.size)


def measure(
    xyz: np.ndarray, ring: np.ndarray | None = None, height: int = 1
) -> tuple[int | None, str | None, float | None, float | None]:
    """(beams, how, fov_up, fov_down) of one scan (``xyz`` (N,3) in the sensor frame)."""
    elev = elevation_deg(np.asarray(xyz, dtype=np.float64))
    up = float(np.percentile(elev, 99.9)) if elev.size else None
    down = float(np.percentile(elev, 0.1)) if elev.size else None
    if ring is not None and ring.size:
        return ring_count(ring), "ring field", up, down
    if 1 < height <= 256:
        return height, "organised height", up, down
    beams = beams_from_scan_order(xyz)
    if beams is not None:
        return beams, "scan order", up, down
    beams = estimate_beams(elev)
    return beams, ("elevation histogram" if beams else None), up, down


def _cloud_xyz(cloud: Cloud) -> np.ndarray:
    """(N,3) float64 points of a decoded cloud."""
    return np.stack([cloud.column(c).astype(np.float64) for c in "xyz"], 1)


def cloud_measure(
    cloud: Cloud, xyz: np.ndarray | None = None
) -> tuple[int | None, str | None, float | None, float | None]:
    """``measure`` of one decoded cloud (``xyz``: its points when the caller has them already)."""
    ring = cloud.column("ring") if "ring" in cloud.field_names else None
    return measure(_cloud_xyz(cloud) if xyz is None else xyz, ring, cloud.height)


def cloud_beams(cloud: Cloud, xyz: np.ndarray | None = None) -> tuple[int | None, str | None]:
    """(beams, how) of one decoded cloud: the one count ``info`` reports and ``label`` warns with."""
    beams, how, _, _ = cloud_measure(cloud, xyz)
    return beams, how


def cloud_fit_warning(cloud: Cloud, preset: Preset) -> str | None:
    """``fit_warning`` for one decoded cloud (``pipeline.pointcloud.Cloud``)."""
    if cloud.num_points == 0:
        return None
    beams, _, up, down = cloud_measure(cloud)
    return fit_warning(preset, beams, up, down)
