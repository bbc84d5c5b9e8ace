"""Real Velodyne recordings that once decoded wrongly or not at all: a VLS-128 ROS 2 bag whose
serialization format is empty (metadata.yaml and the .db3 alike), decoded with its own calibration
against the tier4/nebula ground truth; and VLP-16 packets from older firmware, which carry the
HDL-32E factory byte.

The VLS-128 bag is read in both rosbags versions the project supports: the plain case in the main
environment (rosbags 0.11), its ``ouster``-marked twin in the ouster environment (rosbags 0.9.23,
``.ci/run``: ``-m ouster tests/pipeline/packets``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harpnext.errors import InputError
from pipeline.packets.assembler import ScanAssembler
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


def _clouds(
    path: Path, settings: VelodyneSettings | None = None, until: int | None = None
) -> tuple[list[MessageRecord], list[str]]:
    """The clouds the packets of ``path`` give and the notes said; ``until``: stop after the packet
    message of this log time (the rest of the log is not decoded)."""
    notes: list[str] = []
    asm = ScanAssembler(velodyne=settings, note=notes.append)
    out: list[MessageRecord] = []
    with open_source(path) as src:
        notes += getattr(src, "notes", [])
        for rec in src.records():
            out += asm.expand(rec)
            if until is not None and rec.log_time >= until:
                return out, notes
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


def test_within_agrees_with_all_pairs():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1, 1, (300, 3)), rng.uniform(-1, 1, (400, 3))
    for radius in (0.05, 0.1, 0.3):
        pairs = np.linalg.norm(a[:, None] - b[None], axis=2).min(1) <= radius
        assert np.array_equal(within(a, b, radius), pairs) and 0 < pairs.mean() < 1


@pytest.fixture(scope="module")
def vls128(shared) -> dict:
    """The truth scan, and ours decoded with the sample's calibration and 0.3-300 m in each timing
    (the bag decoded once per timing for the module); ``notes``: the firing decode's."""
    samples = shared / "samples"
    out: dict = {"truth": read_pcd(samples / VLS128_TRUTH)}
    for timing in ("firing", "ros-driver"):
        settings = VelodyneSettings(
            calibration=samples / VLS128_CALIBRATION, min_range=0.3, max_range=300.0, timing=timing
        )
        clouds, notes = _clouds(samples / VLS128_BAG, settings, until=VLS128_TRUTH_LOG_TIME)
        out[timing] = _xyz(next(c for c in clouds if c.log_time == VLS128_TRUTH_LOG_TIME))
        out[f"{timing} notes"] = notes
    return out


def test_vls128_with_its_calibration_matches_the_nebula_ground_truth(vls128):
    truth, ours = vls128["truth"], vls128["firing"]
    assert len(truth) == 208_680 and len(ours) == 209_907
    near = within(truth, ours, 0.05)
    # measured: 81.1 % within 5 cm (55.1 % within 2 cm); ranges and elevations agree to 1e-5 m and
    # 1e-7 deg. The rest are the azimuths of lasers 0-95 beyond ~20 m, turned by their firing time
    # here and not by the ROS drivers (up to 0.12 deg): --velodyne-timing ros-driver (next test).
    assert 0.80 < near.mean() < 0.85 and 0.53 < within(truth, ours, 0.02).mean() < 0.58
    far = np.linalg.norm(truth, axis=1) > 20.0
    assert near[~far].mean() > 0.99  # within 20 m, 0.12 deg is under 5 cm
    # the file's distance_resolution (7 mm) would stretch every range by 1.75: the 4 mm unit is used
    assert np.median(np.linalg.norm(ours, axis=1)) == pytest.approx(
        np.median(np.linalg.norm(truth, axis=1)), rel=0.01
    )


def test_vls128_timed_as_the_ros_drivers_matches_the_nebula_ground_truth(vls128):
    truth, ours = vls128["truth"], vls128["ros-driver"]
    assert len(ours) == 209_907
    # measured: 100.0 % within 5 cm, 99.68 % within 2 cm (the rest beyond 130 m, where the drivers'
    # 0.01-degree azimuth steps are over 2 cm)
    assert within(truth, ours, 0.05).mean() >= 0.999 and within(truth, ours, 0.02).mean() >= 0.99
    assert np.allclose(np.linalg.norm(ours, axis=1), np.linalg.norm(vls128["firing"], axis=1), atol=1e-5)
    assert np.array_equal(ours[:, 2], vls128["firing"][:, 2])  # only the azimuths turn
    assert any("VLS128 azimuths timed as the ROS drivers do" in n for n in vls128["ros-driver notes"])
    assert not any("ROS drivers" in n for n in vls128["firing notes"])


def test_vls128_calibration_note_names_the_ignored_distance_resolution(vls128):
    assert any("distance_resolution 0.007 ignored" in n and "4 mm" in n for n in vls128["firing notes"])


def test_ros_driver_timing_with_the_built_in_vls128_calibration_ranks_the_lasers_alike(shared):
    import velodyne_decoder as vd

    from pipeline.packets.velodyne_timing import ring_to_laser

    sample = vd.Calibration.read(str(shared / "samples" / VLS128_CALIBRATION))
    built_in = ring_to_laser(vd.Calibration.default_calibs[vd.Model.VLS128])
    assert np.array_equal(built_in, ring_to_laser(sample)) and sorted(built_in) == list(range(128))


def test_ros_driver_timing_leaves_other_models_as_decoded_with_a_note(shared):
    bag = shared / "samples" / "velodyne-vlp16/1673400471837873222"
    plain, _ = _clouds(bag)
    timed, notes = _clouds(bag, VelodyneSettings(timing="ros-driver"))
    assert all(np.array_equal(_xyz(a), _xyz(b)) for a, b in zip(plain, timed, strict=True))
    assert any("applies to the VLS-128 only: VLP16 decoded as is" in n for n in notes)


def test_velodyne_timing_flows_from_the_command_line_and_keys_a_fleet(shared, capsys):
    from pipeline.cli import main
    from pipeline.commands.options import LabelFlags
    from pipeline.fleet.resume import output_settings
    from pipeline.label import LabelOptions

    opts = LabelFlags(velodyne_timing="ros-driver").label_options(input=None, output=None)
    assert opts.velodyne() == VelodyneSettings(timing="ros-driver")
    assert LabelOptions(input=None, output=None).velodyne() is None
    plain = output_settings(LabelOptions(input=None, output=None), "mcap")
    assert "velodyne_timing" not in plain  # fleets labelled before the option existed still resume
    assert output_settings(opts, "mcap")["velodyne_timing"] == "ros-driver"
    with pytest.raises(InputError, match="--velodyne-timing 'ros'"):
        VelodyneSettings(timing="ros")

    capsys.readouterr()
    vlp16 = str(shared / "samples" / "velodyne-vlp16/1673400471837873222")
    assert main(["info", vlp16, "--velodyne-timing", "ros-driver", "--json"]) == 0
    (topic,) = [t for t in json.loads(capsys.readouterr().out)["topics"] if "sensor" in t]
    assert any("applies to the VLS-128 only" in n for n in topic["sensor"]["notes"])
    assert main(["info", vlp16, "--velodyne-timing", "ros"]) == 2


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
