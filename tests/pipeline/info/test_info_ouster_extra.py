"""``info`` on an Ouster packet bag without the ``ouster`` extra says the extra is missing, on the
packet topics only, wherever the metadata topic lies."""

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
    if where != "none":
        assert not topics["/os_node/metadata"]["lidar"]
        assert "packets_note" not in topics["/os_node/metadata"]
