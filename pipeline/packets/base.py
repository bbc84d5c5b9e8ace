"""What a packet decoder returns: one full rotation as arrays, and a description of the sensor."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from types import ModuleType

import numpy as np

from harpnext.errors import InputError


class MissingExtraError(InputError):
    """A packet topic or pcap needs an optional library that is not installed."""


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` or raise a one-line :class:`MissingExtraError` naming the extra to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{what} needs the optional library {module.split('.')[0]}",
            hint=f"pip install 'harpnext[{extra}]'",
        ) from exc


@dataclass
class Rotation:
    """One full rotation of a spinning LiDAR as an (H, W) grid of points.

    Velodyne clouds are unorganised (H = 1, one entry per return); Ouster clouds are organised
    H beams x W columns, destaggered, with NaN coordinates where there was no return.
    ``time`` is seconds since ``stamp_ns`` (the first point's time); ``ring`` the beam index.
    """

    xyz: np.ndarray  # (H, W, 3) float32, metres, sensor frame
    intensity: np.ndarray  # (H, W) float32, 0..255
    ring: np.ndarray  # (H, W) uint16
    time: np.ndarray  # (H, W) float32 seconds since stamp_ns
    stamp_ns: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.xyz.shape[0], self.xyz.shape[1]

    @property
    def valid(self) -> int:
        """Number of points with finite coordinates."""
        return int(np.isfinite(self.xyz).all(axis=-1).sum())


@dataclass
class SensorDescription:
    """What ``harpnext info`` reports for a packet topic or pcap."""

    vendor: str
    model: str
    beams: int
    columns_per_rotation: int
    rotation_hz: float | None
    decoder: str  # library and version that decoded the packets
    notes: tuple[str, ...] = ()  # what was decided about the packets (e.g. a model told apart by its firing)

    def as_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["notes"] = list(self.notes)
        return out
