"""``info`` on an Ouster packet bag without the ``ouster`` extra says the extra is missing, on the
lidar packet topic only (not the metadata or the IMU packet topic), wherever the metadata topic lies."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pipeline.info import inspect_log
from tests.helpers.packets import OUSTER_SAMPLE, write_ouster_bag


@pytest.fixture
def no_ouster_sdk(monkeypatch: pytest.MonkeyPatch) -> None:
    """Imports of ``ouster.sdk`` fail, as they do where the extra is not installed."""
    for name in ("ouster", "ouster.sdk", "ouster.sdk.core"):
        monkeypatch.setitem(sys.modules, name, None)


@pytest.mark.parametrize("where", ["first", "last", "none"])
def test_ouster_bag_names_the_missing_extra(
    shared: Path, tmp_path: Path, no_ouster_sdk: None, where: str
) -> None:
    meta = (shared / "samples" / f"{OUSTER_SAMPLE}.json").read_text()
    path = tmp_path / "ouster.bag"
    packets = [(1_000_000_000 + i * 1000, bytes(8448)) for i in range(20)]
    write_ouster_bag(
        path, packets, None if where == "none" else meta, ros1=True, metadata_first=where == "first"
    )
    topics = {t["topic"]: t for t in inspect_log(path)["topics"]}
    lidar = topics["/os_node/lidar_packets"]
    assert lidar["lidar"] and "cloud" not in lidar
    assert "needs the optional library ouster" in lidar["packets_note"]
    assert "harpnext[ouster]" in lidar["packets_note"]
    imu = topics["/os_node/imu_packets"]  # the same PacketMsg type, 48-byte IMU packets
    assert imu["count"] == 1 and not imu["lidar"] and "packets_note" not in imu
    if where != "none":
        assert not topics["/os_node/metadata"]["lidar"]
        assert "packets_note" not in topics["/os_node/metadata"]


@pytest.mark.parametrize("encoding", ["ros1", "cdr"])
def test_imu_packets_are_told_from_lidar_packets_by_size(encoding: str) -> None:
    import numpy as np

    from pipeline.packets.messages import deserialize, is_ouster_imu_packet, serialize, typestore

    name = "ouster_ros/msg/PacketMsg" if encoding == "ros1" else "ouster_sensor_msgs/msg/PacketMsg"
    kind = typestore(encoding == "ros1").types[name]
    for size, imu in ((48, True), (47, False), (64, False), (8448, False)):
        data = serialize(kind(buf=np.zeros(size, np.uint8)), name, encoding)
        assert len(deserialize(data, name, encoding).buf) == size
        assert is_ouster_imu_packet(data, name, encoding) is imu
    assert not is_ouster_imu_packet(bytes(52), "velodyne_msgs/msg/VelodyneScan", encoding)
