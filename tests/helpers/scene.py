"""A small synthetic street with known labels, and a rule-based segmenter that labels it.

``write_scene_log`` writes a ROS 2 MCAP (with the real mcap_ros2 writer) holding ``/lidar/points``
and ``/lidar/points/ground_truth``; ``RuleSegmenter`` stands in for the network where a test needs
known predictions (it has the interface ``run_label`` uses: preset, class names, predict). Its rule:
the car block (8..12 m ahead, |y| < 2) is ``car``, everything else ``driveable_surface``, except the
ground left of y > 15 m, which it calls ``terrain`` while the truth says ``driveable_surface``: those
points disagree. Scores come from intensity, which falls with the scan index, so the last scan has
the lowest mean score.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from harpnext.inference.segmenter import Prediction
from harpnext.presets import get_preset
from tests.helpers.logs import Layout, SampleCloud, write_ros2_mcap

CAR, ROAD, TERRAIN = 3, 10, 13  # nuscenes16 class ids
CAR_XY = (10.0, 0.0)  # centre of the car block
DISAGREE_XY = (0.0, 25.0)  # a ground spot the rule calls terrain, the truth driveable_surface
PLAIN = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("intensity", "f4", 12, 1)], 16)
WITH_LABEL = Layout(
    [
        ("x", "f4", 0, 1),
        ("y", "f4", 4, 1),
        ("z", "f4", 8, 1),
        ("intensity", "f4", 12, 1),
        ("label", "u1", 16, 1),
    ],
    20,
)


def scene_points(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xyz (N,3) float32, intensity (N,) float32, truth (N,) uint8) of scan ``k``."""
    rng = np.random.default_rng(k)
    g = np.linspace(-30.0, 30.0, 61, dtype=np.float32)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    ground = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -1.7, np.float32)], 1)
    cx, cy = np.meshgrid(np.linspace(8.0, 12.0, 21), np.linspace(-2.0, 2.0, 21), indexing="ij")
    car = np.stack([cx.ravel(), cy.ravel(), np.full(cx.size, 0.0)], 1).astype(np.float32)
    xyz = np.concatenate([ground[(np.abs(ground[:, 0] - 10) > 2.5) | (np.abs(ground[:, 1]) > 2.5)], car])
    xyz = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) > 1.0]
    truth = np.full(len(xyz), ROAD, np.uint8)
    truth[xyz[:, 2] > -1.0] = CAR
    truth[rng.permutation(len(xyz))[:5]] = 255  # a few ignored points
    intensity = np.full(len(xyz), 240.0 - 60.0 * k, np.float32)
    return xyz.astype(np.float32), intensity, truth


def _cloud(layout: Layout, fields: dict[str, np.ndarray], stamp_ns: int, xyz: np.ndarray) -> SampleCloud:
    n = len(xyz)
    dt = np.dtype(
        {
            "names": [f[0] for f in layout.fields],
            "formats": ["<" + f[1] for f in layout.fields],
            "offsets": [f[2] for f in layout.fields],
            "itemsize": layout.point_step,
        }
    )
    arr = np.zeros(n, dtype=dt)
    for name, values in fields.items():
        arr[name] = values
    return SampleCloud(layout, arr.tobytes(), n, xyz.astype(np.float64), fields["intensity"], stamp_ns)


def write_scene_log(path: Path, scans: int = 3, truth: bool = True) -> Path:
    """A ROS 2 MCAP of ``scans`` scene scans (and their ground truth)."""
    points, gts = [], []
    for k in range(scans):
        xyz, inten, lab = scene_points(k)
        stamp = 1_700_000_000_000_000_000 + k * 100_000_000
        base = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "intensity": inten}
        points.append(_cloud(PLAIN, base, stamp, xyz))
        gts.append(_cloud(WITH_LABEL, {**base, "label": lab}, stamp, xyz))
    clouds = {"/lidar/points": points}
    if truth:
        clouds["/lidar/points/ground_truth"] = gts
    write_ros2_mcap(path, clouds, chatter=1, attachment=False)
    return path


class RuleSegmenter:
    """Labels scene scans by position (see the module docstring); no network."""

    def __init__(self, preset: str = "nuscenes"):
        from harpnext.data.labelsets import get_labelset

        self.preset = get_preset(preset)
        self.class_names = get_labelset(self.preset.labelset).class_names
        self.weights_sha256 = "0" * 64
        self.device = torch.device("cpu")
        self.precision = "fp32"

    def predict(self, scans, *, uncertainty: bool = False) -> list[Prediction]:
        out = []
        for pts in scans:
            pts = np.asarray(pts)
            labels = np.full(len(pts), ROAD, np.uint8)
            labels[pts[:, 2] > -1.0] = CAR
            labels[(pts[:, 1] > 15.0) & (pts[:, 2] < -1.0)] = TERRAIN
            scores = np.clip(pts[:, 3] / 255.0, 0.05, 1.0).astype(np.float32)
            ent = (1.0 - scores).astype(np.float32) if uncertainty else None
            out.append(Prediction(labels, scores, ent))
        return out


def label_scene(src: Path, out: Path, **options) -> Path:
    """Label a scene log with :class:`RuleSegmenter` through the real label job."""
    from pipeline.label import LabelOptions, run_label

    run_label(LabelOptions(input=src, output=out, quiet=True, **options), segmenter=RuleSegmenter())
    return out
