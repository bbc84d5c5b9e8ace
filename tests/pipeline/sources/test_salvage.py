"""``--salvage`` resynchronises after damage, like ``mcap recover``: later chunks are not lost.

A 12-scan log whose first chunk declares a wrong size keeps the 11 scans of the later chunks, in
MCAP files, ROS 1 bags (compressed and uncompressed chunks) and ROS 2 bags with MCAP storage; the
skipped region is reported with its bytes and messages.
"""

from __future__ import annotations

import json
import struct

import pytest

from pipeline.cli import main
from pipeline.records import MessageRecord
from pipeline.sources.factory import open_source
from pipeline.sources.ros1_stream import _records as ros1_records
from tests.helpers.logs import (
    make_cloud,
    make_weights,
    read_mcap,
    write_ros1_bag,
    write_ros2_bag,
    write_ros2_mcap,
)
from tests.helpers.training import MICRO_PRESET

pytestmark = pytest.mark.usefixtures("one_torch_thread")


CLOUDS = {"/points": [make_cloud("plain", 60, seed=i) for i in range(12)]}


def _mcap_records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records up to the footer."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def _mcap_first_chunk(data: bytes) -> tuple[int, int, int]:
    """(offset, length, messages) of the first chunk; its messages from the indexes after it."""
    recs = _mcap_records(data)
    i = next(i for i, r in enumerate(recs) if r[1] == 0x06)
    n = 0
    for _, op, length in recs[i + 1 :]:
        if op != 0x07:
            break
        n += (length - 6) // 16
    return recs[i][0], recs[i][2], n


def _read(path):
    with open_source(path, salvage=True) as src:
        msgs = [r for r in src.records() if isinstance(r, MessageRecord)]
        return msgs, list(src.damage)


def _scans(msgs):
    return [r.log_time for r in msgs if r.channel.topic == "/points"]


def _set_u64(data: bytes, at: int, value: int) -> bytes:
    out = bytearray(data)
    struct.pack_into("<Q", out, at, value)
    return bytes(out)


@pytest.fixture(scope="module")
def mcap_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "drive.mcap"
    write_ros2_mcap(path, CLOUDS, chatter=2, chunk_size=512, metadata=False, attachment=False)
    with open_source(path) as src:
        full = [r for r in src.records() if isinstance(r, MessageRecord)]
    return path, path.read_bytes(), _scans(full)


@pytest.mark.parametrize("wrong", ["longer", "shorter", "huge"])
def test_mcap_first_chunk_with_a_wrong_size_keeps_the_later_11_scans(tmp_path, mcap_log, wrong):
    _, data, scans = mcap_log
    offset, length, in_chunk = _mcap_first_chunk(data)
    declared = {"longer": length + 100, "shorter": length - 50, "huge": 1 << 50}[wrong]
    path = tmp_path / "damaged.mcap"
    path.write_bytes(_set_u64(data, offset + 1, declared))
    msgs, damage = _read(path)
    assert len(scans) == 12 and _scans(msgs) == scans[1:]
    assert len(damage) == 1
    d = damage[0]
    # the whole first chunk is skipped, up to its message index, which says what it held
    assert d.start == offset and d.end == offset + 9 + length and d.messages_lost == in_chunk
    assert d.bytes_lost == 9 + length


def test_mcap_storage_of_a_ros2_bag_is_salvaged_too(tmp_path):
    bag = tmp_path / "bag"
    write_ros2_bag(bag, CLOUDS, storage="mcap", chatter=2)
    storage = next(bag.glob("*.mcap"))
    data = storage.read_bytes()
    offset, length, _ = _mcap_first_chunk(data)
    with open_source(bag) as src:
        full = _scans([r for r in src.records() if isinstance(r, MessageRecord)])
    storage.write_bytes(_set_u64(data, offset + 1, length + 33))
    msgs, damage = _read(bag)
    # rosbags writes one uncompressed chunk: its own records are found again, nothing is lost
    assert len(damage) == 1 and damage[0].start == offset and damage[0].bytes_lost < 100
    assert len(full) == 12 and _scans(msgs) == full


def _ros1_first_chunk(data: bytes) -> tuple[int, int, int]:
    """(offset, header length, messages) of a bag's first chunk."""
    mv = memoryview(data)[13:]
    recs = [(off + 13, op, h) for op, h, _, off in ros1_records(mv)]
    i = next(i for i, r in enumerate(recs) if r[1] == 5)
    n = 0
    for _, op, h in recs[i + 1 :]:
        if op != 4:
            break
        n += struct.unpack("<I", h["count"])[0]
    return recs[i][0], struct.unpack_from("<I", data, recs[i][0])[0], n


@pytest.mark.parametrize("compression", ["bz2", None])
@pytest.mark.parametrize("wrong", ["data-longer", "data-huge", "size-field"])
def test_ros1_bag_first_chunk_with_a_wrong_size_keeps_the_later_scans(tmp_path, compression, wrong):
    path = tmp_path / "drive.bag"
    write_ros1_bag(path, CLOUDS, chatter=2, chunk_threshold=800, compression=compression)
    data = path.read_bytes()
    with open_source(path) as src:
        scans = _scans([r for r in src.records() if isinstance(r, MessageRecord)])
    offset, hlen, in_chunk = _ros1_first_chunk(data)
    damaged = bytearray(data)
    if wrong == "size-field":
        at = damaged.index(b"size=", offset) + 5
        struct.pack_into("<I", damaged, at, struct.unpack_from("<I", damaged, at)[0] + 7)
    else:
        at = offset + 4 + hlen
        dlen = struct.unpack_from("<I", damaged, at)[0]
        struct.pack_into("<I", damaged, at, dlen + 100 if wrong == "data-longer" else 0xFFFFFFF0)
    path.write_bytes(bytes(damaged))
    msgs, damage = _read(path)
    assert len(scans) == 12 and damage and damage[0].start == offset
    if compression:  # a compressed chunk is lost whole; its index records say how many messages
        assert _scans(msgs) == scans[1:]
        assert len(damage) == 1 and damage[0].messages_lost == in_chunk
    else:  # an uncompressed chunk's own records are found again: nothing is lost
        assert _scans(msgs) == scans


def test_label_salvage_reports_what_was_lost(tmp_path, capsys):
    full = tmp_path / "full.mcap"  # 3 scans: the network is the slow part on a shared CPU
    write_ros2_mcap(full, {"/points": CLOUDS["/points"][:3]}, chatter=2, chunk_size=512, metadata=False)
    data = full.read_bytes()
    offset, length, in_chunk = _mcap_first_chunk(data)
    inp, out = tmp_path / "damaged.mcap", tmp_path / "out.mcap"
    inp.write_bytes(_set_u64(data, offset + 1, length + 100))
    weights = make_weights(tmp_path / "w.safetensors", MICRO_PRESET)
    args = ["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu"]
    assert main(args) == 1 and not out.exists()
    capsys.readouterr()
    assert main([*args, "--salvage"]) == 0
    text = capsys.readouterr().err + capsys.readouterr().out
    res = read_mcap(out)
    assert sum(1 for m in res["messages"] if m[0] == "/points/labelled") == 2
    meta = res["metadata"]["harpnext"]
    assert meta["salvaged_at"] == f"byte {offset}"
    (d,) = json.loads(meta["salvage_damage"])
    assert (d["start"], d["bytes_lost"], d["messages_lost"]) == (offset, 9 + length, in_chunk)
    assert f"{9 + length} bytes and {in_chunk} messages of any topic skipped" in text
