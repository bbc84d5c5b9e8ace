"""What the user may tell the Velodyne decoder: the model, a calibration file, the range window.

velodyne-decoder takes the model from the packets' factory byte, a calibration in the ROS
``velodyne_pointcloud`` driver's YAML layout (``lasers:`` with ``rot_correction``,
``vert_correction`` ... per laser, ``distance_resolution``), and a min/max range; these settings are
handed to its ``Config`` as they are, so the decoding stays the library's.

Two corrections are made before the library sees them, each said in a note:

- the VLS-128 (Alpha Prime) packet format fixes the distance unit at 4 mm, so a calibration file
  whose ``distance_resolution`` says otherwise (tier4/nebula's VLS-128 file says 7 mm; nebula
  ignores the field for this model) would scale every range: the 4 mm unit is used;
- a model named by the user (``--sensor-model``) or recognised by its firing pattern that differs
  from the packets' factory byte: the byte is rewritten in memory to the model's, since the library
  refuses packets whose byte does not match the model it is told. The input is never modified.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harpnext.errors import InputError

#: velodyne-decoder's model -> the factory byte (packet offset 1205) of its data packets
FACTORY_BYTE = {
    "HDL32E": 0x21,
    "VLP16": 0x22,
    "PuckLite": 0x22,
    "PuckHiRes": 0x24,
    "VLP32C": 0x28,
    "VLS128": 0xA1,
    "AlphaPrime": 0xA1,
}
#: distance unit (metres) fixed by the packet format, whatever a calibration file says
_FIXED_DISTANCE_RESOLUTION = {"VLS128": 0.004, "AlphaPrime": 0.004}
#: ``--velodyne-timing``: the library's per-laser firing time, or the ROS drivers' VLS-128 azimuths
TIMINGS = ("firing", "ros-driver")
MODEL_CHOICES = (
    "VLP16",
    "PuckHiRes",
    "HDL32E",
    "VLP32A",
    "VLP32B",
    "VLP32C",
    "HDL64E_S2",
    "HDL64E_S3",
    "VLS128",
)


@dataclass(frozen=True)
class VelodyneSettings:
    """The decoder's options: ``model`` a velodyne-decoder model name (None: from the packets),
    ``calibration`` a ROS-driver YAML file (None: the bundled one for the model), the range window in
    metres (300 m: past the farthest rated return of any model; the library's own default is 200),
    ``timing`` the VLS-128 azimuths: ``firing`` (the library's) or ``ros-driver``
    (:mod:`pipeline.packets.velodyne_timing`)."""

    model: str | None = None
    calibration: Path | None = None
    min_range: float = 0.1
    max_range: float = 300.0
    timing: str = "firing"

    def __post_init__(self) -> None:
        if self.timing not in TIMINGS:
            raise InputError(f"--velodyne-timing {self.timing!r}: one of {', '.join(TIMINGS)}")


def _key(name: str) -> str:
    return name.replace("-", "").replace("_", "").replace(" ", "").lower()


def model_named(name: str) -> Any:
    """velodyne-decoder's ``Model`` for a user's spelling ('VLP-16', 'vlp16', 'HDL64E_S3' ...)."""
    from pipeline.packets.velodyne import _vd

    members = _vd().Model.__members__
    found = {_key(k): v for k, v in members.items()}.get(_key(name))
    if found is None:
        raise InputError(
            f"--sensor-model {name!r}: not a Velodyne model velodyne-decoder knows",
            hint="one of " + ", ".join(MODEL_CHOICES),
        )
    return found


def read_calibration(path: Path, model: Any) -> tuple[Any, list[str]]:
    """(the library's Calibration, notes) from a ROS-driver YAML calibration file for ``model``."""
    import yaml

    from pipeline.packets.velodyne import _vd

    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the calibration: {' '.join(str(exc).split())}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("lasers"), list):
        raise InputError(
            f"{path}: not a Velodyne calibration (no 'lasers' list)",
            hint="the ROS velodyne_pointcloud driver's YAML layout",
        )
    notes = []
    fixed = _FIXED_DISTANCE_RESOLUTION.get(model.name)
    given = data.get("distance_resolution")
    if fixed is not None and given is not None and abs(float(given) - fixed) > 1e-9:
        data["distance_resolution"] = fixed
        notes.append(
            f"{path}: distance_resolution {given} ignored: {model.name} packets give ranges in "
            f"{fixed * 1000:g} mm units"
        )
    try:
        return _vd().Calibration.from_string(yaml.safe_dump(data)), notes
    except Exception as exc:  # the library raises RuntimeError/ValueError on a bad file
        raise InputError(f"{path}: velodyne-decoder cannot read the calibration: {exc}") from exc


def with_factory_byte(packets: list[tuple[float, bytes]], model: Any) -> list[tuple[float, bytes]]:
    """``packets`` with the factory byte of ``model`` (unchanged where it has none or they carry it)."""
    byte = FACTORY_BYTE.get(model.name)
    if byte is None:
        return packets
    return [
        (s, d if d[1205] == byte else bytes(d[:1205]) + bytes([byte]) + bytes(d[1206:])) for s, d in packets
    ]


def fires_like_vlp16(packets: list[bytes]) -> bool:
    """Whether packets that call themselves HDL-32E (factory byte 0x21) fire as a VLP-16 does.

    A VLP-16 block holds two firings of the same 16 lasers (channels i and i + 16), 55 us apart, so
    their ranges agree to a few centimetres; an HDL-32E block holds 32 different lasers, whose
    ranges differ by metres wherever the scene is not a sphere around the sensor. The median
    difference over the pairs where both returned decides (at least 200 pairs).
    """
    import numpy as np

    raw = np.frombuffer(b"".join(p[:1200] for p in packets), np.uint8).reshape(-1, 12, 100)[:, :, 4:]
    cells = raw.reshape(len(packets), 12, 32, 3).astype(np.uint16)
    dist = (cells[..., 0] | (cells[..., 1] << 8)).astype(np.float32) * 0.002
    first, second = dist[..., :16], dist[..., 16:]
    both = (first > 0) & (second > 0)
    if both.sum() < 200:
        return False
    return bool(np.median(np.abs(first - second)[both]) < 0.03)
