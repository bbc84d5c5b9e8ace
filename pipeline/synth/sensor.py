"""Rotating multi-beam LiDAR models: beam elevations, firing pattern and noise figures.

Ring 0 is the lowest beam (as the nuScenes HDL-32E and velodyne_pointcloud number them). The sensor spins
clockwise seen from above, starting behind the vehicle, so a scan's seam lies at the rear. Column ``c`` of a
revolution fires at ``c / columns`` of the revolution period; that fraction times the period is the point's
``time`` field.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class SensorModel:
    """One spinning LiDAR: what it sees and how it errs."""

    name: str
    elevations_deg: tuple[float, ...]  # per ring, ascending (ring 0 = lowest)
    columns: int  # firings per revolution
    rate_hz: float = 10.0  # revolutions per second
    min_range: float = 1.0  # returns closer than this are discarded (sensor housing, rack)
    max_range: float = 80.0  # beyond this nothing comes back
    range_sigma: float = 0.02  # 1-sigma range noise in metres
    dropout: float = 0.02  # base probability that a return is lost
    mount_height: float = 1.84  # sensor origin above the road, metres

    @property
    def beams(self) -> int:
        return len(self.elevations_deg)

    @property
    def period(self) -> float:
        """Seconds per revolution."""
        return 1.0 / self.rate_hz

    @property
    def fov_up_deg(self) -> float:
        return max(self.elevations_deg)

    @property
    def fov_down_deg(self) -> float:
        return min(self.elevations_deg)

    @cached_property
    def elevations(self) -> np.ndarray:
        """Beam elevations in radians, (beams,), ascending."""
        return np.radians(np.asarray(self.elevations_deg, dtype=np.float64))

    @cached_property
    def azimuths(self) -> np.ndarray:
        """Azimuth of each column in the sensor frame, radians; clockwise from the rear (+pi)."""
        return np.pi - 2.0 * np.pi * np.arange(self.columns, dtype=np.float64) / self.columns

    @cached_property
    def directions(self) -> np.ndarray:
        """Unit ray directions in the sensor frame, (beams * columns, 3), index = ring * columns + column."""
        el = self.elevations[:, None]
        az = self.azimuths[None, :]
        d = np.stack(
            np.broadcast_arrays(
                np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)
            ),
            axis=-1,
        )
        return d.reshape(-1, 3)

    @cached_property
    def ring_index(self) -> np.ndarray:
        """Ring of every ray, (beams * columns,) uint16."""
        return np.repeat(np.arange(self.beams, dtype=np.uint16), self.columns)

    @cached_property
    def column_time(self) -> np.ndarray:
        """Firing time of every ray since the start of the revolution, seconds, (beams * columns,) float32."""
        t = np.arange(self.columns, dtype=np.float64) / self.columns * self.period
        return np.tile(t, self.beams).astype(np.float32)

    @cached_property
    def ring_gain(self) -> np.ndarray:
        """Per-laser intensity gain (uncalibrated lasers differ by some percent), (beams,), fixed per
        model."""
        rng = np.random.default_rng(zlib.crc32(self.name.encode()))
        return rng.uniform(0.85, 1.15, self.beams).astype(np.float32)

    @cached_property
    def ring_bias(self) -> np.ndarray:
        """Per-laser range offset in metres (residual calibration error), (beams,), fixed per model."""
        rng = np.random.default_rng(zlib.crc32(self.name.encode()) + 1)
        return rng.normal(0.0, 0.01, self.beams).astype(np.float32)

    def column_of_azimuth(self, azimuth: np.ndarray) -> np.ndarray:
        """Fractional (unwrapped) column index at which the sensor points at ``azimuth`` (radians)."""
        return (np.pi - np.asarray(azimuth)) / (2.0 * np.pi) * self.columns


def _spread(lowest: float, highest: float, beams: int) -> tuple[float, ...]:
    """Beam elevations in degrees at even spacing, ascending."""
    return tuple(float(v) for v in np.linspace(lowest, highest, beams))


def _hdl64_elevations() -> tuple[float, ...]:
    """HDL-64E S2 layout: an upper block at 1/3 deg spacing and a lower block at 1/2 deg spacing."""
    upper = np.linspace(2.0, -8.333, 32)
    lower = np.linspace(-8.833, -24.333, 32)
    return tuple(float(v) for v in np.sort(np.concatenate([upper, lower])))


_PRESETS = (
    # Velodyne HDL-32E as mounted on the nuScenes car: 32 beams, +10 .. -30 deg, ~1,084 firings per turn.
    SensorModel(
        "hdl32", _spread(-30.0, 10.0, 32), columns=1084, max_range=80.0, range_sigma=0.02, mount_height=1.84
    ),
    # Velodyne HDL-64E as on the KITTI car: 64 beams, +2 .. -24.3 deg (SemanticKITTI-like), 2,083 columns.
    SensorModel(
        "hdl64", _hdl64_elevations(), columns=2083, max_range=100.0, range_sigma=0.02, mount_height=1.73
    ),
    # Velodyne VLP-16 (Puck): 16 beams, +15 .. -15 deg at 2 deg spacing, 1,800 columns at 10 Hz.
    SensorModel(
        "vlp16", _spread(-15.0, 15.0, 16), columns=1800, max_range=100.0, range_sigma=0.03, mount_height=1.9
    ),
)
SENSORS: dict[str, SensorModel] = {s.name: s for s in _PRESETS}


def get_sensor(name: str) -> SensorModel:
    """A sensor preset by name: ``hdl32`` (default), ``hdl64`` or ``vlp16``."""
    try:
        return SENSORS[name]
    except KeyError:
        raise KeyError(f"unknown sensor {name!r}; choose one of: {', '.join(SENSORS)}") from None
