"""Real Velodyne recordings that once decoded wrongly or not at all: a VLS-128 ROS 2 bag whose
serialization format is empty (metadata.yaml and the .db3 alike), decoded with its own calibration
against the tier4/nebula ground truth; and VLP-16 packets from older firmware, which carry the
HDL-32E factory byte.

The VLS-128 bag is read in both rosbags versions the project supports: the plain case in the main
environment (rosbags 0.11), its ``ouster``-marked twin in the ouster environment (rosbags 0.9.23,
``.ci/run``: ``-m ouster tests/pipeline/packets``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.packets.assembler import ScanAssembler
from pipeline.packets.base import Rotation
from pipeline.packets.velodyne_settings import VelodyneSettings
from pipeline.pointcloud import PointCloud2Codec
from pipeline.sources import MessageRecord, open_source
from tests.helpers.packets import read_pcd, within

pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")

VLS128_BAG = "velodyne-vls128/1614315746471294674"
VLS128_TRUTH = "velodyne-vls128/1585897255376374245.pcd"
VLS128_TRUTH_LOG_TIME = 1585897255376374245
VLS128_CALIBRATION = "velodyne-vls128/VLS128.calibration.yaml"

#: the same test in both rosbags environments (see the module docstring)
both_rosbags = pytest.mark.parametrize(
    "rosbags_env", [pytest.param("main"), pytest.param("ouster", marks=pytest.mark.ouster)]
)


def _clouds(path: Path, settings: VelodyneSettings | None = None) -> tuple[list[MessageRecord], list[str]]:
    notes: list[str] = []
    asm = ScanAssembler(velodyne=settings, note=notes.append)
    out: list[MessageRecord] = []
    with open_source(path) as src:
        notes += getattr(src, "notes", [])
        for rec in src.records():
            out += asm.expand(rec)
    return out + asm.finish(), notes


def _xyz(rec: MessageRecord) -> np.ndarray:
    cloud = PointCloud2Codec(cdr=rec.channel.message_encoding == "cdr").decode(rec.data)
    return np.stack([cloud.column(c).astype(np.float64) for c in "xyz"], 1)


@both_rosbags
def test_vls128_bag_with_empty_serialization_formats_gives_its_four_scans(shared, rosbags_env):
    if rosbags_env == "ouster":
        pytest.importorskip("ouster.sdk", reason="the ouster environment (rosbags 0.9.23) is not this one")
    clouds, notes = _clouds(shared / "samples" / VLS128_BAG)
    assert len(clouds) == 4 and {c.channel.topic for c in clouds} == {"/velodyne_packets"}
    assert any("read as cdr" in n for n in notes)
    assert all(len(_xyz(c)) > 100_000 for c in clouds[1:])  # the first scan starts mid-rotation


def _vls128_truth_and_ours(shared: Path, settings: VelodyneSettings | None) -> tuple[np.ndarray, np.ndarray]:
    clouds, _ = _clouds(shared / "samples" / VLS128_BAG, settings)
    rec = next(c for c in clouds if c.log_time == VLS128_TRUTH_LOG_TIME)
    return read_pcd(shared / "samples" / VLS128_TRUTH), _xyz(rec)


def _driver_timing(points: np.ndarray, calibration: Path) -> np.ndarray:
    """x, y, z of velodyne-decoder's (N, 8) VLS-128 points re-timed as the ROS drivers (nebula,
    velodyne_pointcloud's ``unpack_vls128``) do: they step the azimuth by the block-to-block
    difference times each firing group's fraction of the sequence, and the four blocks of a sequence
    share one azimuth, so banks 1-3 (lasers 0-95) and the packet's last block get no turn at all.
    velodyne-decoder turns every laser by ``rate * (group + 2 * (laser // 64)) * 2.667 us``."""
    import yaml

    lasers = yaml.safe_load(calibration.read_text())["lasers"]
    vert = np.array([entry["vert_correction"] for entry in lasers])
    laser = np.array([entry["laser_id"] for entry in lasers])[np.argsort(vert, kind="stable")]
    laser = laser[points[:, 6].astype(np.int64)]  # the library's ring is the elevation rank
    group, t = laser // 8, points[:, 4].astype(np.float64)
    rate = 360.0 / (t.max() - t.min())  # degrees a second, one rotation a message
    library = rate * (group + 2 * (laser // 64)) * 2.66666e-6
    last_bank_turned = (laser >= 96) & (points[:, 5].astype(np.int64) % 3 < 2)
    driver = np.where(last_bank_turned, rate * 53.333e-6 * 0.05 * (group + group // 8), 0.0)
    turn = np.radians(driver - library)  # azimuth runs clockwise: x = r cos(az), y = -r sin(az)
    x, y = points[:, 0].astype(np.float64), points[:, 1].astype(np.float64)
    c, s = np.cos(turn), np.sin(turn)
    return np.stack([x * c + y * s, y * c - x * s, points[:, 2]], 1)


def test_vls128_with_its_calibration_matches_the_nebula_ground_truth(shared, monkeypatch):
    import pipeline.packets.velodyne as velodyne

    samples = shared / "samples"
    raw: list[np.ndarray] = []
    to_rotation = velodyne.to_rotation

    def keeping(stamp_s: float, points: np.ndarray) -> Rotation:
        raw.append(points)
        return to_rotation(stamp_s, points)

    monkeypatch.setattr(velodyne, "to_rotation", keeping)
    settings = VelodyneSettings(calibration=samples / VLS128_CALIBRATION, min_range=0.3, max_range=300.0)
    truth, ours = _vls128_truth_and_ours(shared, settings)
    assert len(truth) == 208_680 and len(ours) == 209_907
    near = within(truth, ours, 0.05)
    # measured: 81.2 % within 5 cm (55.1 % within 2 cm); ranges and elevations agree to 1e-5 m and
    # 1e-7 deg. The rest are the azimuths of lasers 0-95 beyond ~20 m, turned by their firing time
    # here and not by the drivers (up to 0.12 deg): re-timed as the drivers do, every truth point
    # is within 5 cm (99.7 % within 2 cm; the rest beyond 130 m, the drivers' 0.01-degree azimuth).
    assert 0.80 < near.mean() < 0.85
    far = np.linalg.norm(truth, axis=1) > 20.0
    assert near[~far].mean() > 0.99  # within 20 m, 0.12 deg is under 5 cm
    (points,) = [p for p in raw if len(p) == len(ours)]
    assert np.array_equal(points[:, :3], ours.astype(np.float32))
    retimed = _driver_timing(points, samples / VLS128_CALIBRATION)
    assert within(truth, retimed, 0.05).mean() > 0.999 and within(truth, retimed, 0.02).mean() > 0.99
    # the file's distance_resolution (7 mm) would stretch every range by 1.75: the 4 mm unit is used
    assert np.median(np.linalg.norm(ours, axis=1)) == pytest.approx(
        np.median(np.linalg.norm(truth, axis=1)), rel=0.01
    )


def test_vls128_calibration_note_names_the_ignored_distance_resolution(shared):
    settings = VelodyneSettings(calibration=shared / "samples" / VLS128_CALIBRATION)
    _, notes = _clouds(shared / "samples" / VLS128_BAG, settings)
    assert any("distance_resolution 0.007 ignored" in n and "4 mm" in n for n in notes)


def _pcap_clouds(
    path: Path, settings: VelodyneSettings | None = None
) -> tuple[list[np.ndarray], dict, list[str]]:
    with open_source(path, velodyne=settings) as src:
        clouds = [_xyz(r) for r in src.records() if isinstance(r, MessageRecord)]
        return clouds, dict(src.sensors), list(src.notes)


def test_vlp16_packets_with_the_hdl32e_byte_decode_as_vlp16(shared, tmp_path, capsys):
    from pipeline.cli import main
    from tests.helpers.packets import velodyne_pcap, velodyne_scans, with_factory_byte

    scans = velodyne_scans(shared)
    velodyne_pcap(tmp_path / "vlp16.pcap", scans)
    velodyne_pcap(tmp_path / "old-firmware.pcap", with_factory_byte(scans, 0x21))
    ref, _, _ = _pcap_clouds(tmp_path / "vlp16.pcap")
    ours, sensors, notes = _pcap_clouds(tmp_path / "old-firmware.pcap")
    assert len(ours) == len(ref) > 0 and all(np.array_equal(a, b) for a, b in zip(ours, ref, strict=True))
    ((desc),) = sensors.values()
    assert (desc["model"], desc["beams"]) == ("VLP16", 16)
    (note,) = notes
    assert "HDL-32E factory byte (0x21)" in note and "fire as a VLP-16" in note and "--sensor-model" in note

    _, sensors, notes = _pcap_clouds(tmp_path / "old-firmware.pcap", VelodyneSettings(model="HDL-32E"))
    assert sensors["/velodyne_points"]["model"] == "HDL32E" and not notes  # the user's word wins

    capsys.readouterr()
    assert main(["info", str(tmp_path / "old-firmware.pcap")]) == 0
    out = capsys.readouterr().out
    assert "Velodyne VLP16, 16 beams" in out and "fire as a VLP-16" in out


def test_vlp16_scan_messages_with_the_hdl32e_byte_decode_as_vlp16_with_a_note(shared, tmp_path):
    from tests.helpers.packets import velodyne_scans, with_factory_byte, write_velodyne_mcap

    write_velodyne_mcap(tmp_path / "v.mcap", with_factory_byte(velodyne_scans(shared)[:2], 0x21))
    clouds, notes = _clouds(tmp_path / "v.mcap")
    ref, _ = _clouds(shared / "samples" / "velodyne-vlp16/1673400471837873222")
    assert np.array_equal(_xyz(clouds[0]), _xyz(ref[0]))
    assert any(n.startswith("/velodyne_packets: ") and "fire as a VLP-16" in n for n in notes)
