"""The chunked MCAP writer against mcap's own: the same bytes at mcap's levels, whatever the
threads; read back by mcap's indexed and streaming readers (CRCs checked) and by our source;
message indexes, summary offsets and the summary CRC checked record by record; levels; failures."""

from __future__ import annotations

import io
import struct
import threading
import zlib

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from harpnext.errors import InputError
from pipeline.records import MessageRecord
from pipeline.sinks.mcap_writer import LEVELS, MAGIC, ChunkedWriter, check_compression, default_threads
from pipeline.sources import open_source

KINDS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
MCAP_PYTHON_LEVEL = {"zstd": 3, "lz4": 0, "none": None}  # what mcap 1.6's Writer always writes


def _fill(w, *, messages=300, seed=0, late=True):
    """Schemas, channels (one registered mid-log and, with ``late``, one after the last message),
    messages out of log-time order, metadata and an attachment between them."""
    rng = np.random.default_rng(seed)
    w.start(profile="ros2", library="test")
    s = w.register_schema("pkg/msg/A", "ros2msg", b"int32 x")
    a = w.register_channel("/a", "cdr", s, {"k": "v"})
    b = None
    for i in range(messages):
        size = int(rng.integers(10, 400))
        data = rng.integers(0, 4, size, dtype=np.uint8).tobytes()  # compressible, not trivially
        log_time = 10_000 - i if i % 7 == 0 else 1_000 + i
        w.add_message(b if b is not None and i % 3 == 0 else a, log_time, data, log_time + 1, i)
        if i == 20:
            w.add_metadata("recording", {"car": "x"})
            w.add_attachment(1, 2, "calib.yaml", "text/yaml", b"lidar: 1\n")
        if i == 30:
            b = w.register_channel("/b", "json", 0, {})
    if late:
        w.register_channel("/late", "cdr", s, {})
    w.finish()


def _mcap_writer_bytes(compression, chunk_size, **kw):
    out = io.BytesIO()
    _fill(Writer(out, chunk_size=chunk_size, compression=KINDS[compression]), **kw)
    return out.getvalue()


def _ours(compression="zstd", *, level=None, chunk_size=2000, threads=2, **kw):
    out = io.BytesIO()
    w = ChunkedWriter(out, compression=compression, level=level, chunk_size=chunk_size, threads=threads)
    _fill(w, **kw)
    return out.getvalue()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("chunk_size", [2000, 50, 1 << 20])
def test_at_mcaps_levels_the_file_is_mcaps_byte_for_byte_whatever_the_threads(compression, chunk_size):
    # (a channel registered after the last message is the one difference: mcap's Writer leaves it
    # out of the data section, we keep it there; see the streaming reader test)
    expected = _mcap_writer_bytes(compression, chunk_size, late=False)
    level = MCAP_PYTHON_LEVEL[compression]
    for threads in (0, 1, 3):
        assert _ours(compression, level=level, chunk_size=chunk_size, threads=threads, late=False) == expected


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_level_changes_the_chunks_and_nothing_else(compression):
    low, high, default = LEVELS[compression]
    kw = {"messages": 600, "late": False}
    mcaps = MCAP_PYTHON_LEVEL[compression]
    files = {level: _ours(compression, level=level, **kw) for level in (low, default, mcaps, high)}
    assert files[mcaps] == _mcap_writer_bytes(compression, 2000, **kw)
    assert _ours(compression, **kw) == files[default]
    assert len(files[high]) < len(files[low])
    for level, data in files.items():
        assert _ours(compression, level=level, threads=0, **kw) == data  # threads change nothing
        reader = make_reader(io.BytesIO(data))
        assert [(c.topic, m.log_time, m.sequence, bytes(m.data)) for _, c, m in reader.iter_messages()] == [
            (c.topic, m.log_time, m.sequence, bytes(m.data))
            for _, c, m in make_reader(io.BytesIO(files[default])).iter_messages()
        ]


def test_indexed_and_streaming_readers_see_every_record_with_crcs_checked():
    data = _ours("zstd", level=1, threads=3)
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    stats = summary.statistics
    assert (stats.message_count, stats.schema_count, stats.channel_count) == (300, 1, 3)
    assert (stats.metadata_count, stats.attachment_count) == (1, 1)
    assert stats.chunk_count == len(summary.chunk_indexes) > 10
    assert stats.message_start_time == 1_001 and stats.message_end_time == 10_000
    assert sum(stats.channel_message_counts.values()) == 300
    assert [c.topic for c in summary.channels.values()] == ["/a", "/b", "/late"]
    times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
    assert times == sorted(times) and len(times) == 300
    assert [m.name for m in reader.iter_metadata()] == ["recording"]
    assert [bytes(a.data) for a in reader.iter_attachments()] == [b"lidar: 1\n"]

    records = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
    assert sum(isinstance(r, Message) for r in records) == 300
    assert [r.topic for r in records if isinstance(r, Channel)].count("/late") == 2  # data + summary
    assert sum(isinstance(r, Schema) for r in records) == 2


def test_message_indexes_point_at_their_messages_and_the_summary_crc_holds():
    data = _ours("zstd", threads=2)
    summary = make_reader(io.BytesIO(data)).get_summary()
    seen = 0
    for ci in summary.chunk_indexes:
        at_chunk = io.BytesIO(data[ci.chunk_start_offset :])
        chunk = next(StreamReader(at_chunk, skip_magic=True, emit_chunks=True).records)
        assert isinstance(chunk, Chunk) and isinstance(ci, ChunkIndex)
        raw = zstandard.ZstdDecompressor().decompress(chunk.data)
        assert zlib.crc32(raw) == chunk.uncompressed_crc and len(raw) == ci.uncompressed_size
        for channel_id, offset in ci.message_index_offsets.items():
            opcode, _length, cid, n = struct.unpack_from("<BQHI", data, offset)
            assert (opcode, cid) == (0x07, channel_id)
            for k in range(n // 16):
                log_time, at = struct.unpack_from("<QQ", data, offset + 15 + 16 * k)
                op, _, ch, _, t = struct.unpack_from("<BQHIQ", raw, at)
                assert (op, ch, t) == (0x05, channel_id, log_time)
                assert ci.message_start_time <= t <= ci.message_end_time
                seen += 1
    assert seen == 300
    assert data.endswith(MAGIC)
    footer = next(StreamReader(io.BytesIO(data[-8 - 29 : -8]), skip_magic=True).records)
    assert isinstance(footer, Footer)
    covered = data[footer.summary_start : len(data) - 8 - 4]
    assert zlib.crc32(covered) == footer.summary_crc != 0


def test_our_source_reads_it(tmp_path):
    path = tmp_path / "o.mcap"
    path.write_bytes(_ours("lz4", level=9, threads=1))
    with open_source(path) as src:
        messages = [r for r in src.records() if isinstance(r, MessageRecord)]
    assert len(messages) == 300
    assert {m.channel.topic for m in messages} == {"/a", "/b"}


def test_memory_stays_a_few_chunks_and_threads_stop():
    before = threading.active_count()
    out = io.BytesIO()
    w = ChunkedWriter(out, compression="zstd", chunk_size=100, threads=2)
    w.start(profile="", library="")
    ch = w.register_channel("/t", "raw", 0, {})
    for i in range(200):
        w.add_message(ch, i, bytes(150), i)
        assert len(w._pending) <= 2
    w.finish()
    assert threading.active_count() == before
    assert make_reader(io.BytesIO(out.getvalue())).get_summary().statistics.message_count == 200


def test_a_compression_failure_reaches_the_caller_and_close_stops_the_threads():
    before = threading.active_count()
    w = ChunkedWriter(io.BytesIO(), compression="zstd", chunk_size=100, threads=1)
    w.start(profile="", library="")
    ch = w.register_channel("/t", "raw", 0, {})

    def broken(data):
        raise MemoryError("no room to compress")

    w._compress = broken
    with pytest.raises(MemoryError, match="no room"):
        for i in range(10):
            w.add_message(ch, i, bytes(150), i)
    w.close()
    assert threading.active_count() == before


def test_levels_are_checked():
    assert check_compression("zstd", None) == 1
    assert check_compression("lz4", None) == 0
    assert check_compression("none", None) is None
    assert check_compression("zstd", -7) == -7
    with pytest.raises(InputError, match=r"^lz4 compression level must be within 0\.\.16, not 17$"):
        check_compression("lz4", 17)
    with pytest.raises(InputError, match="needs --compression zstd or lz4"):
        check_compression("none", 3)
    with pytest.raises(InputError, match="unknown compression 'brotli'"):
        ChunkedWriter(io.BytesIO(), compression="brotli")
    assert 1 <= default_threads() <= 4


def test_chunks_of_another_file_are_copied_whole_and_indexed_among_ours(tmp_path):
    """Every chunk of mcap's file copied as it is, with a channel of ours in chunks between them:
    both readers see every message (CRCs checked), indexes and statistics cover both kinds."""
    from pipeline.records import ChunkRecord
    from pipeline.sources.mcap_source import McapSource

    src = tmp_path / "in.mcap"
    src.write_bytes(_mcap_writer_bytes("zstd", 2000, late=False))
    out = io.BytesIO()
    w = ChunkedWriter(out, compression="zstd", level=1, threads=0)
    w.start(profile="ros2", library="test")
    ours = None
    copied = 0
    with McapSource(src) as source:
        for rec in source.records(chunks=True):
            if isinstance(rec, ChunkRecord):
                for s in rec.schemas:
                    w.register_schema(s.name, s.encoding, s.data, id=s.id, written=True)
                for c in rec.channels:
                    sid = c.schema.id if c.schema else 0
                    w.register_channel(c.topic, c.message_encoding, sid, c.metadata, id=c.id, written=True)
                w.add_chunk(
                    rec.record,
                    compression=rec.compression,
                    start_time=rec.start_time,
                    end_time=rec.end_time,
                    uncompressed_size=rec.uncompressed_size,
                    index=rec.index,
                )
                copied += 1
                if ours is None:
                    ours = w.register_channel("/ours", "cdr", 0, {}, id=10)  # /b takes 2 later
                w.add_message(ours, rec.start_time, b"x" * copied, rec.start_time, copied)
    w.finish()
    data = out.getvalue()
    expected = [
        (c.topic, m.log_time, m.sequence, bytes(m.data))
        for _, c, m in make_reader(io.BytesIO(src.read_bytes())).iter_messages(log_time_order=False)
    ]
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    got = [
        (c.topic, m.log_time, m.sequence, bytes(m.data))
        for _, c, m in reader.iter_messages(log_time_order=False)
    ]
    assert [m for m in got if m[0] != "/ours"] == expected
    assert [m[2] for m in got if m[0] == "/ours"] == list(range(1, copied + 1))
    assert copied > 10
    summary = reader.get_summary()
    assert {i: c.topic for i, c in summary.channels.items()} == {1: "/a", 2: "/b", 10: "/ours"}
    assert summary.statistics.message_count == 300 + copied
    on_b = sum(m[0] == "/b" for m in expected)
    assert summary.statistics.channel_message_counts == {1: 300 - on_b, 2: on_b, 10: copied}
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    seen = 0
    for ci in summary.chunk_indexes:  # each message index points at its message
        at_chunk = io.BytesIO(data[ci.chunk_start_offset :])
        chunk = next(StreamReader(at_chunk, skip_magic=True, emit_chunks=True).records)
        assert isinstance(chunk, Chunk) and len(chunk.data) == ci.compressed_size
        raw = zstandard.ZstdDecompressor().decompress(chunk.data)
        for channel_id, offset in ci.message_index_offsets.items():
            n = struct.unpack_from("<BQHI", data, offset)[3]
            for k in range(n // 16):
                log_time, at = struct.unpack_from("<QQ", data, offset + 15 + 16 * k)
                op, _, ch, _, t = struct.unpack_from("<BQHIQ", raw, at)
                assert (op, ch, t) == (0x05, channel_id, log_time)
                seen += 1
    assert seen == 300 + copied
    streamed = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
    assert sum(isinstance(r, Message) for r in streamed) == 300 + copied
    with pytest.raises(ValueError, match="channel id 2 is taken"):
        w.register_channel("/again", "cdr", 0, {}, id=2)
