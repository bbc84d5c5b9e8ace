"""Velodyne packets -> rotations, decoded by ``velodyne-decoder`` (the ``velodyne`` extra).

A ``velodyne_msgs/VelodyneScan`` message is one rotation already cut by the ROS driver, so each
message becomes one :class:`Rotation` (:class:`VelodyneScanDecoder`). A pcap is a plain packet
stream; :class:`VelodyneStreamDecoder` lets the library cut it into rotations and drops the partial
rotations at either end.

The model (VLP-16, VLP-32C, HDL-32E, HDL-64E, VLS-128, ...) is detected by the library from the
packets' factory bytes. Where the library bundles the manufacturer's calibration file for the
detected model (the files the ROS ``velodyne_pointcloud`` driver ships), that calibration is used;
HDL-64E S2/S3 units carry theirs in the packets' status bytes, which the library reads once enough
packets have been seen.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from pipeline.errors import LogError
from pipeline.packets.base import Rotation, SensorDescription, require
from pipeline.packets.velodyne_settings import (
    VelodyneSettings,
    fires_like_vlp16,
    model_named,
    read_calibration,
    with_factory_byte,
)
from pipeline.packets.velodyne_timing import RETIMED_MODELS, ring_to_laser, ros_driver_timing

BEAMS = {
    "HDL64E_S1": 64,
    "HDL64E_S2": 64,
    "HDL64E_S3": 64,
    "HDL32E": 32,
    "VLP32A": 32,
    "VLP32B": 32,
    "VLP32C": 32,
    "VLP16": 16,
    "PuckLite": 16,
    "PuckHiRes": 16,
    "VLS128": 128,
    "AlphaPrime": 128,
}
_BUNDLED_CALIBRATION = {
    "VLP16": "VLP-16.yml",
    "PuckLite": "VLP-16.yml",
    "PuckHiRes": "Puck Hi-Res.yml",
    "VLP32A": "VLP-32A.yml",
    "VLP32B": "VLP-32B.yml",
    "VLP32C": "VLP-32C.yml",
    "HDL32E": "HDL-32E.yml",
    "AlphaPrime": "Alpha Prime.yml",
}
_HDL64E_MAX_BUFFERED_PACKETS = 20_000  # the calibration needs 1,820 status bytes, one a packet


def _vd() -> ModuleType:
    return require("velodyne_decoder", "velodyne", "decoding Velodyne packets")


def library_version() -> str:
    from importlib.metadata import version

    _vd()
    return f"velodyne-decoder {version('velodyne-decoder')}"


def _config_for(model: Any, settings: VelodyneSettings) -> tuple[Any, list[str]]:
    """(Config, notes): the user's calibration file, else the bundled one for ``model`` where the
    library ships one, else its built-in one; the settings' range window."""
    vd = _vd()
    ranges = {"min_range": settings.min_range, "max_range": settings.max_range}
    if settings.calibration is not None:
        calibration, notes = read_calibration(settings.calibration, model)
        return vd.Config(model=model, calibration=calibration, **ranges), notes
    name = _BUNDLED_CALIBRATION.get(model.name)
    path = Path(vd.__path__[0]) / "calibrations" / name if name else None
    if path is None or not path.is_file():
        return vd.Config(model=model, **ranges), []
    return vd.Config(model=model, calibration=vd.Calibration.read(str(path)), **ranges), []


def _is_hdl64e(packets: list[bytes]) -> bool:
    """HDL-64E packets cycle status bytes where newer models keep constant factory bytes."""
    tails = [bytes(p[-2:]) for p in packets[:5]]
    return len(tails) == 5 and any(t != tails[0] for t in tails)


def _packet_vector(packets: list[tuple[float, bytes]]) -> Any:
    """The library's PacketVector of (host stamp in seconds, 1206 bytes) packets."""
    vd = _vd()
    pv = vd.PacketVector()
    for stamp, data in packets:
        pv.append(vd.VelodynePacket(stamp, data))
    return pv


def _packet_model(packets: list[tuple[float, bytes]]) -> Any:
    """The model the packets' factory bytes name, as the library reads them."""
    vd = _vd()
    probe = vd.ScanDecoder(vd.Config())
    try:
        probe.decode(_packet_vector(packets))
    except Exception as exc:  # the library raises RuntimeError/ValueError on bad packets
        raise LogError(f"velodyne-decoder cannot decode the packets: {exc}") from exc
    return probe.model_id


def _probed_config(
    packets: list[tuple[float, bytes]], settings: VelodyneSettings
) -> tuple[Any, Any, list[str]]:
    """(model, Config, notes) for packets whose factory bytes name the model (all but the HDL-64E).

    The user's ``settings.model`` wins; HDL-32E packets that fire as a VLP-16 does are a VLP-16
    (older VLP-16 firmware sends the HDL-32E byte).
    """
    vd = _vd()
    notes: list[str] = []
    if settings.model is not None:
        model = model_named(settings.model)
    else:
        model = _packet_model(packets)
        if model.name == "HDL32E" and fires_like_vlp16([d for _, d in packets]):
            model = vd.Model.VLP16
            notes.append(
                "the packets carry the HDL-32E factory byte (0x21) but fire as a VLP-16 (each block "
                "fires the same 16 lasers twice): decoded as VLP-16; --sensor-model names the model"
            )
    config, calibration_notes = _config_for(model, settings)
    return model, config, notes + calibration_notes


def _hdl64e_config(raw: list[bytes], refusal: str, settings: VelodyneSettings) -> tuple[Any, Any] | None:
    """(model, Config) from the calibration in HDL-64E status bytes; None while it is incomplete.

    ``refusal``: the ``LogError`` message once more than ``_HDL64E_MAX_BUFFERED_PACKETS`` packets
    have not completed it.
    """
    vd = _vd()
    try:
        status = vd.hdl64e.read_status_info(raw)
    except ValueError:
        if len(raw) > _HDL64E_MAX_BUFFERED_PACKETS:
            raise LogError(refusal) from None
        return None
    import yaml

    calib = vd.hdl64e.status_info_to_calib_dict(status)
    model = vd.Model.HDL64E_S2 if calib["status"].get("Model") == "S2" else vd.Model.HDL64E_S3
    calibration = vd.Calibration.from_string(yaml.dump(calib))
    return model, vd.Config(
        model=model, calibration=calibration, min_range=settings.min_range, max_range=settings.max_range
    )


def to_rotation(stamp_s: float, points: np.ndarray) -> Rotation:
    """The library's (N, 8) array (x, y, z, intensity, time, column, ring, return type) as a Rotation.

    Its ``time`` is relative to the scan stamp; here it is shifted so the first point is at 0 and
    the stamp is that first point's time.
    """
    n = points.shape[0]
    t = points[:, 4].astype(np.float64)
    t0 = float(t.min()) if n else 0.0
    return Rotation(
        xyz=np.ascontiguousarray(points[:, :3], dtype=np.float32).reshape(1, n, 3),
        intensity=points[:, 3].astype(np.float32).reshape(1, n),
        ring=points[:, 6].astype(np.uint16).reshape(1, n),
        time=(t - t0).astype(np.float32).reshape(1, n),
        stamp_ns=round((stamp_s + t0) * 1e9),
    )


class _Described:
    """What both decoders share: the settings, the model, the notes, and for ``describe`` the widest
    column and each rotation's span."""

    def __init__(self, settings: VelodyneSettings | None, note: Callable[[str], None]) -> None:
        _vd()  # fail early, in one line, without the extra
        self.settings = settings or VelodyneSettings()
        self._say = note
        self.notes: list[str] = []  # what was decided about the packets, said once through ``note``
        self.model: Any = None  # the library's Model, once the packets (or the user) have named it
        self.columns = 0
        self.spans: list[float] = []
        self._lasers: np.ndarray | None = None  # laser id by ring, when re-timed as the ROS drivers

    def _timed(self, points: np.ndarray) -> np.ndarray:
        """The library's points, re-timed as the ROS drivers do where asked (VLS-128 only)."""
        return points if self._lasers is None else ros_driver_timing(points, self._lasers)

    def _set_timing(self, config: Any) -> list[str]:
        """The laser ids by ring for ``--velodyne-timing ros-driver`` (the calibration decoded
        with); the note that says what was done."""
        if self.settings.timing != "ros-driver":
            return []
        name = self.model.name
        if name not in RETIMED_MODELS:
            return [f"--velodyne-timing ros-driver applies to the VLS-128 only: {name} decoded as is"]
        calibration = config.calibration
        if calibration is None:
            calibration = _vd().Calibration.default_calibs[self.model]
        self._lasers = ring_to_laser(calibration)
        return [f"{name} azimuths timed as the ROS drivers do (--velodyne-timing ros-driver)"]

    def _note(self, points: np.ndarray) -> None:
        if points.shape[0]:
            self.columns = max(self.columns, int(points[:, 5].max()) + 1)
            self.spans.append(float(points[:, 4].max() - points[:, 4].min()))

    def _configure(self, head: list[tuple[float, bytes]], refusal: str) -> Any | None:
        """The library's Config for the first packets (``head``), the model and notes set; None while
        an HDL-64E calibration is incomplete (``refusal``: the error once it never completes)."""
        raw = [d for _, d in head]
        notes: list[str] = []
        if _is_hdl64e(raw) and self.settings.calibration is None and self.settings.model is None:
            found = _hdl64e_config(raw, refusal, self.settings)
            if found is None:
                return None
            self.model, config = found
        else:
            self.model, config, notes = _probed_config(head, self.settings)
        for text in notes + self._set_timing(config):
            self.notes.append(text)
            self._say(text)
        return config

    def _packets(self, packets: list[tuple[float, bytes]]) -> list[tuple[float, bytes]]:
        """The packets as the library is to see them: with the factory byte of the model decided on."""
        return with_factory_byte(packets, self.model)

    def describe(self) -> SensorDescription:
        """Model, beams, firing columns per rotation and rotation rate (from a rotation's time span)."""
        name = self.model.name if self.model is not None else "unknown"
        span = float(np.median(self.spans)) if self.spans else 0.0
        return SensorDescription(
            vendor="Velodyne",
            model=name,
            beams=BEAMS.get(name, 0),
            columns_per_rotation=self.columns,
            rotation_hz=round(1.0 / span, 2) if span > 0 else None,
            decoder=library_version(),
            notes=tuple(self.notes),
        )


class VelodyneScanDecoder(_Described):
    """``VelodyneScan`` packets (one rotation a message) -> :class:`Rotation` s."""

    def __init__(
        self, settings: VelodyneSettings | None = None, note: Callable[[str], None] = lambda text: None
    ) -> None:
        super().__init__(settings, note)
        self._decoder: Any = None  # the library's ScanDecoder, once the model is known
        self._pending: list[list[tuple[float, bytes]]] = []

    def _decode(self, packets: list[tuple[float, bytes]]) -> Rotation:
        pv = _packet_vector(self._packets(packets))
        try:
            stamp, points = self._decoder.decode(pv)
        except Exception as exc:  # the library raises RuntimeError/ValueError on bad packets
            raise LogError(f"velodyne-decoder cannot decode the scan: {exc}") from exc
        points = self._timed(points)
        self._note(points)
        return to_rotation(stamp.host, points)

    def add(self, packets: list[tuple[float, bytes]]) -> list[Rotation]:
        """One scan message's packets as (host stamp in seconds, 1206 bytes); the rotations ready."""
        if not packets:
            return []
        if self._decoder is None:
            head = [p for scan in self._pending for p in scan] + packets
            refusal = f"HDL-64E packets: no valid calibration in their status bytes after {len(head)} packets"
            config = self._configure(head, refusal)
            if config is None:
                self._pending.append(packets)
                return []
            self._decoder = _vd().ScanDecoder(config)
        scans, self._pending = [*self._pending, packets], []
        return [self._decode(s) for s in scans]

    def finish(self) -> list[Rotation]:
        if self._pending:
            raise LogError("HDL-64E packets: the log ended before their status bytes held a full calibration")
        return []


class VelodyneStreamDecoder(_Described):
    """A plain stream of packets (pcap) -> full rotations, cut by the library at its cut angle."""

    def __init__(
        self, settings: VelodyneSettings | None = None, note: Callable[[str], None] = lambda text: None
    ) -> None:
        super().__init__(settings, note)
        self._decoder: Any = None  # the library's StreamDecoder, once the model is known
        self._head: list[tuple[float, bytes]] = []
        self._emitted = 0

    def _full(self, points: np.ndarray) -> bool:
        """A rotation covers the whole circle: every 10-degree azimuth sector has points."""
        if points.shape[0] == 0:
            return False
        az = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
        return bool((np.bincount((az // 10).astype(np.int64), minlength=36)[:36] > 0).all())

    def _take(self, result: tuple[Any, np.ndarray] | None) -> list[Rotation]:
        """The rotation the library cut, unless it is the first and does not cover the circle."""
        if result is None:
            return []
        stamp, points = result
        first = self._emitted == 0
        self._emitted += 1
        if first and not self._full(points):
            return []
        points = self._timed(points)
        self._note(points)
        return [to_rotation(stamp.host, points)]

    def add(self, stamp_s: float, data: bytes) -> list[Rotation]:
        """One pcap packet (capture stamp in seconds, 1206 bytes); the rotations it completes."""
        if self._decoder is not None:
            ((stamp_s, data),) = self._packets([(stamp_s, data)])
            return self._take(self._decoder.decode(stamp_s, data))
        self._head.append((stamp_s, data))
        if len(self._head) < 5:
            return []
        config = self._configure(self._head, "HDL-64E pcap: no valid calibration in the status bytes")
        if config is None:
            return []
        self._decoder = _vd().StreamDecoder(config)
        head, self._head = self._packets(self._head), []
        out: list[Rotation] = []
        for s, d in head:
            out += self._take(self._decoder.decode(s, d))
        return out

    def finish(self) -> list[Rotation]:
        """The rest after the last cut, if it is a full rotation."""
        if self._decoder is None:
            return []
        result = self._decoder.finish()
        if result is None or not self._full(result[1]):
            return []
        points = result[1]
        if self.spans and float(points[:, 4].max() - points[:, 4].min()) < 0.99 * float(
            np.median(self.spans)
        ):
            return []  # shorter than the rotations before it: the capture stopped mid-rotation
        return self._take(result)
