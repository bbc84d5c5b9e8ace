"""The pcap source: Velodyne pcaps (written here with dpkt from the sample's real packets) and the
real Ouster pcap, decoded into one PointCloud2 record per full rotation; bad pcaps refused in one line."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.errors import LogError
from pipeline.pointcloud import PointCloud2Codec
from pipeline.sources import detect_container, open_source
from tests.helpers.packets import velodyne_pcap, velodyne_scans


def test_pcap_and_pcapng_are_recognised(tmp_path):
    p = tmp_path / "a.pcap"
    p.write_bytes(b"\xd4\xc3\xb2\xa1" + bytes(20))
    assert detect_container(p) == "pcap"
    ng = tmp_path / "a.pcapng"
    ng.write_bytes(b"\x0a\x0d\x0d\x0a" + bytes(20))
    with pytest.raises(LogError, match="pcapng") as err:
        detect_container(ng)
    assert "editcap -F pcap" in str(err.value)


def test_velodyne_pcap_gives_full_rotations_like_the_bag(shared, tmp_path):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    scans = velodyne_scans(shared)
    n = velodyne_pcap(tmp_path / "vlp16.pcap", scans)
    assert n > 550
    with open_source(tmp_path / "vlp16.pcap") as src:
        assert (src.container, src.profile) == ("pcap", "ros2")
        recs = list(src.records())
        assert src.progress() == 1.0
        sensor = src.sensors["/velodyne_points"]
    assert sensor["model"] == "VLP16" and sensor["beams"] == 16
    # 4 messages of packets, each a full rotation: the library cuts the stream at its own angle
    # and drops a partial rotation at either end, so 3 or 4 full ones remain
    assert 3 <= len(recs) <= 4
    for rec in recs:
        assert rec.channel.topic == "/velodyne_points" and rec.channel.message_encoding == "cdr"
        cloud = PointCloud2Codec(cdr=True).decode(rec.data)
        assert 14_000 < cloud.num_points < 15_500  # one full VLP-16 rotation in dual-return mode
        az = np.degrees(np.arctan2(cloud.column("y"), cloud.column("x"))) % 360
        assert np.histogram(az, bins=36, range=(0, 360))[0].min() > 0
        t = cloud.column("time")
        assert t.min() == 0.0 and 0.09 < t.max() < 0.11
    assert all(a.log_time < b.log_time for a, b in itertools.pairwise(recs))


def test_pcap_without_velodyne_packets_names_the_metadata_option(tmp_path):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    import dpkt

    with open(tmp_path / "x.pcap", "wb") as f:
        w = dpkt.pcap.Writer(f)
        for i in range(20):
            w.writepkt(bytes(dpkt.ethernet.Ethernet(data=b"x" * 100)), ts=i * 0.01)
    with (
        open_source(tmp_path / "x.pcap") as src,
        pytest.raises(LogError, match="no full Velodyne rotation") as err,
    ):
        list(src.records())
    assert "--sensor-metadata" in str(err.value)


def test_truncated_pcap_keeps_the_rotations_before_the_cut(shared, tmp_path):
    """dpkt reads a cut last record as a short packet: the full rotations before it are kept."""
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    velodyne_pcap(tmp_path / "v.pcap", velodyne_scans(shared))
    raw = (tmp_path / "v.pcap").read_bytes()
    (tmp_path / "cut.pcap").write_bytes(raw[: len(raw) * 3 // 4 + 7])
    with open_source(tmp_path / "v.pcap") as src:
        full = list(src.records())
    with open_source(tmp_path / "cut.pcap") as src:
        cut = list(src.records())
    assert 1 <= len(cut) < len(full)
    assert [r.data for r in cut] == [r.data for r in full[: len(cut)]]


def test_made_vlp16_pcap_always_runs(tmp_path):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    from tests.helpers.packets import vlp16_scans

    velodyne_pcap(tmp_path / "v.pcap", vlp16_scans(rotations=3))
    with open_source(tmp_path / "v.pcap") as src:
        recs = list(src.records())
        # the library cuts at its own angle, a packet's worth (24 columns) from where the scans were cut
        assert abs(src.sensors["/velodyne_points"]["columns_per_rotation"] - 1800) <= 24
    assert 2 <= len(recs) <= 3
    for rec in recs:
        assert abs(PointCloud2Codec(cdr=True).decode(rec.data).num_points - 1800 * 16) <= 24 * 16


def test_less_than_a_rotation_of_velodyne_packets_gets_no_ouster_hint(shared, tmp_path):
    pytest.importorskip("velodyne_decoder", reason="the velodyne extra is not installed")
    from tests.helpers.packets import _typestore

    ts = _typestore(False)
    t, raw = velodyne_scans(shared)[1]
    msg = ts.deserialize_cdr(raw, "velodyne_msgs/msg/VelodyneScan")
    msg.packets = msg.packets[:20]  # a tenth of a turn
    velodyne_pcap(
        tmp_path / "short.pcap", [(t, bytes(ts.serialize_cdr(msg, "velodyne_msgs/msg/VelodyneScan")))]
    )
    with open_source(tmp_path / "short.pcap") as src, pytest.raises(LogError) as err:
        list(src.records())
    assert "20 Velodyne data packets" in str(err.value) and "less than one turn" in str(err.value)
    assert err.value.hint is None or "Ouster" not in err.value.hint
