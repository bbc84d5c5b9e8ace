"""The streaming MCAP source: every layout the mcap writer makes, and damaged files."""

from __future__ import annotations

import struct

import pytest
from mcap.writer import CompressionType, IndexType, Writer

from pipeline.errors import CorruptLogError, LogError
from pipeline.sources import AttachmentRecord, MessageRecord, MetadataRecord, open_source
from tests.helpers.logs import make_cloud, read_mcap, write_ros2_mcap


def _records(path):
    with open_source(path) as src:
        return list(src.records())


def _messages(records):
    return [
        (r.channel.topic, r.log_time, r.publish_time, r.sequence, bytes(r.data))
        for r in records
        if isinstance(r, MessageRecord)
    ]


@pytest.fixture(scope="module")
def ros2_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "drive.mcap"
    clouds = {"/points": [make_cloud("padded", 300, seed=i) for i in range(3)]}
    write_ros2_mcap(path, clouds, chatter=3, chunk_size=2048)
    return path


def test_stream_matches_the_mcap_reader(ros2_log):
    recs = _records(ros2_log)
    ref = read_mcap(ros2_log)
    assert _messages(recs) == [(t, lt, pt, s, d) for t, _, _, lt, pt, s, d in ref["messages"]]
    assert [r for r in recs if isinstance(r, MetadataRecord)] == [
        MetadataRecord("recording", {"vehicle": "test-car", "driver": "pytest"})
    ]
    att = [r for r in recs if isinstance(r, AttachmentRecord)]
    assert [(a.name, a.media_type, a.log_time, a.create_time, bytes(a.data)) for a in att] == ref[
        "attachments"
    ]
    src = open_source(ros2_log)
    assert (src.container, src.profile) == ("mcap", "ros2")
    src.close()


def _writer(path, *, chunk_size: int, chunked: bool = True, compression=CompressionType.ZSTD, indexed=True):
    """mcap's writer with every index and summary record (``indexed``) or none of them, started."""
    w = Writer(
        str(path),
        chunk_size=chunk_size,
        compression=compression,
        use_chunking=chunked,
        index_types=IndexType.ALL if indexed else IndexType.NONE,
        repeat_channels=indexed,
        repeat_schemas=indexed,
        use_statistics=indexed,
        use_summary_offsets=indexed,
    )
    w.start(profile="", library="pytest")
    return w


def _write_plain(path, *, chunked: bool, compression=CompressionType.ZSTD, indexed: bool = True):
    w = _writer(path, chunk_size=512, chunked=chunked, compression=compression, indexed=indexed)
    sid = w.register_schema("demo", "jsonschema", b"{}")
    cid = w.register_channel("/demo", "json", sid, {"k": "v"})
    for i in range(40):
        w.add_message(cid, log_time=i * 10, data=b'{"i": %d}' % i, publish_time=i * 10 + 1, sequence=i)
    w.finish()


@pytest.mark.parametrize(
    "chunked,compression,indexed",
    [
        (True, CompressionType.ZSTD, False),
        (True, CompressionType.LZ4, True),
        (True, CompressionType.NONE, False),
        (False, CompressionType.NONE, False),
        (False, CompressionType.NONE, True),
    ],
)
def test_unindexed_unchunked_and_compressed_files(tmp_path, chunked, compression, indexed):
    path = tmp_path / "x.mcap"
    _write_plain(path, chunked=chunked, compression=compression, indexed=indexed)
    msgs = _messages(_records(path))
    assert msgs == [("/demo", i * 10, i * 10 + 1, i, b'{"i": %d}' % i) for i in range(40)]
    ch = next(r for r in _records(path) if isinstance(r, MessageRecord)).channel
    assert (ch.metadata, ch.schema.name, ch.schema.encoding) == ({"k": "v"}, "demo", "jsonschema")


@pytest.mark.parametrize("chunked", [True, False])
def test_truncation_says_where_and_keeps_complete_messages(tmp_path, chunked):
    path = tmp_path / "x.mcap"
    _write_plain(path, chunked=chunked, indexed=False)  # no summary: data end, footer, magic = 50 bytes
    full = path.read_bytes()
    everything = _messages(_records(path))
    for cut in [*list(range(20, len(full) - 50, 97)), len(full) - 51]:  # cuts all through the data section
        bad = tmp_path / "cut.mcap"
        bad.write_bytes(full[:cut])
        got = []
        with pytest.raises(CorruptLogError) as err, open_source(bad) as src:
            for r in src.records():
                if isinstance(r, MessageRecord):
                    got.append((r.channel.topic, r.log_time, r.publish_time, r.sequence, bytes(r.data)))
        msg = str(err.value)
        assert "byte" in msg and "--salvage" in msg and err.value.where
        assert got == everything[: len(got)]  # a prefix of the log, every message complete


def test_corrupt_chunk_fails_its_crc(tmp_path):
    path = tmp_path / "x.mcap"
    _write_plain(path, chunked=True, compression=CompressionType.NONE)
    data = bytearray(path.read_bytes())
    i = data.index(b'{"i": 20}')
    data[i + 6] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="CRC"):
        _records(path)


def test_garbage_record_length_is_caught(tmp_path):
    path = tmp_path / "x.mcap"
    _write_plain(path, chunked=False)
    data = bytearray(path.read_bytes())
    # the first record after the magic is the header: make its declared length absurd
    data[9:17] = (2**62).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="truncated header record"):
        open_source(path)


@pytest.mark.parametrize(
    "content,match",
    [(b"", "empty"), (b"hello world, not a log", "not an MCAP"), (b"\x89MCAP0\r\n", "truncated")],
)
def test_not_a_log(tmp_path, content, match):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=match):
        _records(path)


def test_missing_file(tmp_path):
    with pytest.raises(LogError, match="no such file"):
        open_source(tmp_path / "nope.mcap")


@pytest.mark.parametrize("salvage", [False, True])
def test_header_with_invalid_utf8_is_a_corrupt_log(tmp_path, salvage):
    """Found by fuzzing: a bit flip in the header's library string raised UnicodeDecodeError (exit 3)."""
    path = tmp_path / "x.mcap"
    _write_plain(path, chunked=True)
    data = bytearray(path.read_bytes())
    data[8 + 9 + 4 + 4] = 0xEF  # first byte of the library string (the profile is empty)
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="unreadable header record"):
        open_source(path, salvage=salvage)


def _spy_streamed(monkeypatch):
    from pipeline.sources import mcap_source

    calls = []
    streamed = mcap_source._zstd_bounded

    def spy(payload, limit):
        calls.append(limit)
        return streamed(payload, limit)

    monkeypatch.setattr(mcap_source, "_zstd_bounded", spy)
    return mcap_source, calls


def test_a_chunk_that_records_its_size_is_decompressed_in_one_call(monkeypatch):
    import zstandard

    mcap_source, streamed = _spy_streamed(monkeypatch)
    data = bytes(range(256)) * 3000
    frame = zstandard.compress(data)  # one-shot, as the mcap writers compress chunks
    assert mcap_source._zstd_chunk(memoryview(frame), len(data)) == data
    assert streamed == []
    with pytest.raises(zstandard.ZstdError):  # a cut frame cannot fill the size it records
        mcap_source._zstd_chunk(memoryview(frame[:-8]), len(data))


def test_a_chunk_without_a_trusted_size_is_streamed_within_its_declared_size(monkeypatch):
    import zstandard

    mcap_source, streamed = _spy_streamed(monkeypatch)
    data = bytes(range(256)) * 3000
    unsized = zstandard.ZstdCompressor(write_content_size=False).compress(data)
    assert mcap_source._zstd_chunk(memoryview(unsized), len(data)) == data
    sized = zstandard.compress(data)
    assert len(mcap_source._zstd_chunk(memoryview(sized), 1000)) == 1001  # disagrees: one byte past
    monkeypatch.setattr(mcap_source, "ONE_SHOT_MAX", len(data) - 1)  # a claim over the cap
    assert mcap_source._zstd_chunk(memoryview(sized), len(data)) == data
    assert streamed == [len(data), 1000, len(data)]


def _two_channel_log(path, *, indexed: bool = True):
    """/a from the start, /b registered mid-log (its channel record inside a later chunk)."""
    w = _writer(path, chunk_size=300, indexed=indexed)
    sid = w.register_schema("demo", "jsonschema", b"{}")
    a = w.register_channel("/a", "json", sid, {})
    b = None
    for i in range(30):
        if i == 12:
            b = w.register_channel("/b", "json", sid, {"k": "v"})
        w.add_message(
            b if b is not None and i % 2 else a, log_time=100 + i, data=b'{"i": %d}' % i, publish_time=i
        )
    w.finish()


def test_chunks_come_whole_before_their_messages_with_their_index(tmp_path):
    from mcap.reader import make_reader

    from pipeline.records import ChunkRecord
    from pipeline.sources.mcap_source import McapSource

    path = tmp_path / "x.mcap"
    _two_channel_log(path)
    data = path.read_bytes()
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    with McapSource(path) as src:
        assert src.summary_ids() == (frozenset({1}), frozenset({1, 2}))
        records = list(src.records(chunks=True))
    chunks = [r for r in records if isinstance(r, ChunkRecord)]
    assert len(chunks) == len(indexes) > 3
    for chunk, ci in zip(chunks, indexes, strict=True):  # the chunk record's body, byte for byte
        assert (
            bytes(chunk.record) == data[ci.chunk_start_offset + 9 : ci.chunk_start_offset + ci.chunk_length]
        )
        assert (chunk.compression, chunk.uncompressed_size) == ("zstd", ci.uncompressed_size)
        assert (chunk.start_time, chunk.end_time) == (ci.message_start_time, ci.message_end_time)
        at = records.index(chunk)
        mine = records[at + 1 : at + 1 + chunk.messages]
        assert all(isinstance(m, MessageRecord) and m.chunk is chunk for m in mine)
        assert {c: [t for t, _ in e] for c, e in chunk.index.items()} == {
            c: [m.log_time for m in mine if m.channel.id == c] for c in {m.channel.id for m in mine}
        }
        assert {c.id for c in chunk.message_channels} == set(chunk.index)
    for chunk, ci in zip(chunks, indexes, strict=True):  # what the file's message index records say
        theirs = {}
        for channel_id, offset in ci.message_index_offsets.items():
            _, _, _, n = struct.unpack_from("<BQHI", data, offset)
            entries = struct.unpack_from(f"<{n // 8}Q", data, offset + 15)
            theirs[channel_id] = list(zip(entries[::2], entries[1::2], strict=True))
        assert theirs == chunk.index
    assert [c.topic for ch in chunks for c in ch.channels] == ["/a", "/b"]  # defined inside, once
    assert [s.name for ch in chunks for s in ch.schemas] == ["demo"]
    assert _messages(records) == _messages(_records(path))  # the same messages as without chunks
    assert not any(isinstance(r, ChunkRecord) for r in _records(path))


def test_a_file_without_a_summary_lists_no_ids(tmp_path):
    from pipeline.sources.mcap_source import McapSource

    path = tmp_path / "x.mcap"
    _two_channel_log(path, indexed=False)
    with McapSource(path) as src:
        assert src.summary_ids() == (frozenset(), frozenset())
        assert len(_messages(src.records(chunks=True))) == 30  # reading goes on where it was
