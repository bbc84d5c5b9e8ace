"""Ouster lidar packets -> rotations, assembled by ``ouster-sdk`` (the ``ouster`` extra).

The sensor metadata (the JSON the sensor serves, which the ROS driver publishes on its
``metadata`` topic and which sits beside a pcap) gives the packet format and the beam geometry.
Packets are batched into frames by ``FrameBatcher``; coordinates come from the SDK's ``XYZLut``
(metres, sensor frame). Each frame becomes one organised :class:`Rotation`, H beams x W columns,
destaggered like ouster-ros's point clouds, with NaN where the return has ``RANGE == 0``;
intensity is the calibrated REFLECTIVITY (0..255), time the column timestamp since the first
valid column.
"""

from __future__ import annotations

import warnings
from types import ModuleType
from typing import Any

import numpy as np

from pipeline.errors import LogError
from pipeline.packets.base import Rotation, SensorDescription, require

_PLAUSIBLE_EPOCH_NS = 10**18  # 2001-09: sensor clocks below this count from boot, not from 1970


def _core() -> ModuleType:
    return require("ouster.sdk.core", "ouster", "decoding Ouster packets")


def require_sdk() -> None:
    """Raise :class:`MissingExtraError` now when ``ouster-sdk`` is missing: checked on a topic's first
    packet, so the error names that topic, before its packets wait for a metadata topic."""
    _core()


def library_version() -> str:
    from importlib.metadata import version

    _core()
    return f"ouster-sdk {version('ouster-sdk')}"


def sensor_info(metadata: str, where: str) -> Any:
    """The SDK's SensorInfo from a metadata JSON string; a one-line error if it is not one."""
    core = _core()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return core.SensorInfo(metadata)
    except Exception as exc:  # the SDK raises RuntimeError/ValueError on bad metadata
        first = " ".join(str(exc).split())[:200]
        raise LogError(f"{where}: not Ouster sensor metadata: {first}") from exc


def frame_to_rotation(info: Any, lut: Any, frame: Any, host_ns: int | None) -> Rotation:
    """One complete LidarFrame (or LidarScan) as a destaggered Rotation with NaN for no return."""
    core = _core()
    rng = frame.field("RANGE")
    xyz = lut(frame).astype(np.float32)
    valid = rng > 0
    xyz[~valid] = np.nan
    refl = np.clip(frame.field("REFLECTIVITY").astype(np.float32), 0.0, 255.0)
    h, w = rng.shape
    ts = np.asarray(frame.timestamp, dtype=np.int64)
    good = ts[ts > 0]
    t0 = int(good.min()) if good.size else 0
    col_t = np.where(ts > 0, (ts - t0) * 1e-9, 0.0).astype(np.float32)
    time = np.broadcast_to(col_t, (h, w))
    ring = np.broadcast_to(np.arange(h, dtype=np.uint16)[:, None], (h, w))

    def d(a: np.ndarray) -> np.ndarray:
        return core.destagger(info, np.ascontiguousarray(a))

    xyz = np.stack([d(xyz[..., i]) for i in range(3)], axis=-1)
    stamp = t0 if t0 >= _PLAUSIBLE_EPOCH_NS or host_ns is None else host_ns
    return Rotation(xyz, d(refl), d(ring).astype(np.uint16), d(time).astype(np.float32), stamp)


def describe_info(info: Any) -> SensorDescription:
    """Model, beams, columns and rotation rate from the sensor metadata."""
    fps = getattr(info.format, "fps", 0) or 0
    mode = str(info.config.lidar_mode) if info.config.lidar_mode is not None else ""
    if not fps and "x" in mode:
        try:
            fps = int(mode.rsplit("x", 1)[-1])
        except ValueError:
            fps = 0
    return SensorDescription(
        vendor="Ouster",
        model=str(info.prod_line),
        beams=int(info.format.pixels_per_column),
        columns_per_rotation=int(info.format.columns_per_frame),
        rotation_hz=float(fps) if fps else None,
        decoder=library_version(),
    )


class OusterDecoder:
    """Lidar packets (bytes + host time) -> one Rotation per complete frame.

    The SDK's objects (``info``: its SensorInfo, ``lut``: its XYZLut) are untyped, hence ``Any``.
    """

    def __init__(self, metadata: str, where: str = "sensor metadata"):
        core = _core()
        self.info = sensor_info(metadata, where)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.format = core.PacketFormat(self.info)
            self.lut = core.XYZLut(self.info)
            self._batcher = core.FrameBatcher(self.info)
        self.packet_size = int(self.format.lidar_packet_size)
        self._frame = core.LidarFrame(self.info)
        self._first_host: int | None = None
        self.skipped = 0  # packets of another size (IMU packets on the same topic, other profiles)
        self.incomplete = 0  # frames dropped because packets were missing

    def add(self, data: bytes | memoryview, host_ns: int) -> list[Rotation]:
        core = _core()
        if len(data) != self.packet_size:
            self.skipped += 1
            return []
        pk = core.LidarPacket(self.format)
        pk.buf[:] = np.frombuffer(data, dtype=np.uint8)
        pk.host_timestamp = int(host_ns)
        if self._first_host is None:
            self._first_host = int(host_ns)
        if not self._batcher.batch(pk, self._frame):
            return []
        frame, first = self._frame, self._first_host
        self._frame, self._first_host = core.LidarFrame(self.info), None
        if not frame.complete():
            self.incomplete += 1
            return []
        return [frame_to_rotation(self.info, self.lut, frame, first)]

    def finish(self) -> list[Rotation]:
        """Nothing: a frame still being batched at the end of the log is not a full rotation."""
        return []

    def describe(self) -> SensorDescription:
        return describe_info(self.info)
