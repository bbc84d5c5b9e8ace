"""A chunked MCAP writer that takes a compression level and compresses full chunks on worker threads.

Why not mcap's own Python ``Writer``: in mcap 1.6 it compresses each chunk on the thread that adds
the message filling it, always at zstd's level 3 (lz4's 0), and offers no level. Compression is
most of the label job's I/O time (``benchmarks/bench_label.py``), and where the network runs off
the CPU (a GPU) the job waits on its I/O, so here the level is a parameter and each full chunk is
compressed by a small thread pool (zstd and lz4 release the GIL) while the caller goes on filling
the next. The default zstd level is 1, the default of MCAP's C++ writer: on a 16-scan labelled log
it compresses in 0.09 s against level 3's 0.20 s, and labelled logs came out 2-6 % larger. At level
3 (lz4: 0) the file is byte for byte what mcap's Python writer writes, but for a schema or channel
registered after the last message, which mcap's leaves out of the data section and we keep.
Chunks are written in the order they were filled, and a chunk's bytes depend only on its content
and the level, so the file is the same byte for byte with any number of threads.
``add_chunk`` copies a chunk of another MCAP as it is (compressed bytes, CRC) and indexes it
like ours: the label job's originals need no second compression.

The records are mcap's (``mcap.records``), serialised by mcap's ``RecordBuilder``, in the layout its
``Writer`` uses: schema and channel records inside the chunk that is open when they are
registered, one message index record per channel after each chunk, then a summary with every
schema and channel, the statistics, the chunk, attachment and metadata indexes, the summary
offsets and the footer's summary CRC. Readers that use the index and readers that stream both
read it (tests: ``tests/pipeline/sinks/test_mcap_writer.py``).
"""

from __future__ import annotations

import os
import threading
import zlib
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from harpnext.errors import InputError

MAGIC = b"\x89MCAP0\r\n"

#: compression -> (lowest level, highest level, default level)
LEVELS: dict[str, tuple[int, int, int] | None] = {
    "zstd": (-7, 22, 1),  # 1: the default of MCAP's C++ writer (mcap-python 1.6 always writes 3)
    "lz4": (0, 16, 0),
    "none": None,
}


def check_compression(compression: str, level: int | None) -> int | None:
    """The level to use for ``compression`` (its default when ``level`` is None); ``InputError`` for
    an unknown compression, a level out of its range, or a level with ``none``."""
    if compression not in LEVELS:
        raise InputError(f"unknown compression {compression!r}; choose zstd, lz4 or none")
    bounds = LEVELS[compression]
    if bounds is None:
        if level is not None:
            raise InputError("--compression-level needs --compression zstd or lz4")
        return None
    low, high, default = bounds
    if level is None:
        return default
    if not low <= level <= high:
        raise InputError(f"{compression} compression level must be within {low}..{high}, not {level}")
    return level


def default_threads() -> int:
    """Compression threads when none are asked for: one per two cores, at most 4 (the label job's
    network and decode thread use the rest)."""
    return max(1, min(4, (os.cpu_count() or 1) // 2))


def _compressor(compression: str, level: int | None) -> Callable[[bytes], bytes]:
    """A function compressing one chunk; zstd keeps one compression context per thread."""
    if compression == "zstd":
        import zstandard

        assert level is not None  # check_compression gives zstd and lz4 a level

        local = threading.local()

        def zstd(data: bytes) -> bytes:
            ctx = getattr(local, "ctx", None)
            if ctx is None:
                ctx = local.ctx = zstandard.ZstdCompressor(level=level)
            return ctx.compress(data)

        return zstd
    if compression == "lz4":
        import lz4.frame

        return lambda data: lz4.frame.compress(data, compression_level=level)
    return lambda data: data


@dataclass
class _OpenChunk:
    """The records of the chunk being filled, with its message index and time range."""

    records: RecordBuilder = field(default_factory=RecordBuilder)
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    messages: int = 0
    start_time: int = 0
    end_time: int = 0


@dataclass
class _FullChunk:
    """A chunk handed to the pool: its index, times and size, and the future (CRC, compressed bytes)."""

    index: dict[int, list[tuple[int, int]]]
    start_time: int
    end_time: int
    size: int
    compressed: Future[tuple[int, bytes]]


class ChunkedWriter:
    """Writes an MCAP to ``stream`` (which it never closes): ``start``, register schemas and channels,
    add messages, metadata and attachments, then ``finish``. ``close`` stops the compression threads
    without finishing (after a failure); ``finish`` calls it too.

    ``threads`` = 0 compresses on the calling thread; None picks :func:`default_threads`. At most
    ``threads`` + 1 full chunks wait to be written, so memory stays a few chunks whatever the log.
    """

    def __init__(
        self,
        stream: BinaryIO,
        *,
        compression: str = "zstd",
        level: int | None = None,
        chunk_size: int = 4 * 1024 * 1024,
        threads: int | None = None,
    ):
        self.level = check_compression(compression, level)
        self.compression = compression
        self._name = "" if compression == "none" else compression
        self.chunk_compression = self._name  # as chunk records name it ("" when uncompressed)
        self._compress = _compressor(compression, self.level)
        self._stream = stream
        self._offset = 0
        self._chunk_size = chunk_size
        self._threads = default_threads() if threads is None else threads
        self._pool = (
            ThreadPoolExecutor(self._threads, thread_name_prefix="mcap-compress")
            if self._threads > 0 and compression != "none"
            else None
        )
        self._pending: deque[_FullChunk] = deque()
        self._chunk = _OpenChunk()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts={},
            chunk_count=0,
            message_count=0,
            message_end_time=0,
            message_start_time=0,
            metadata_count=0,
            schema_count=0,
        )

    # ------------------------------------------------------------------------------ the data section
    def _write(self, data: bytes | memoryview) -> int:
        """Write ``data`` at the end of the file; returns the offset it starts at."""
        start = self._offset
        self._stream.write(data)
        self._offset += len(data)
        return start

    def _write_record(self, record: McapRecord) -> tuple[int, int]:
        """Serialise one record at the end of the file; returns (offset, length)."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        return self._write(data), len(data)

    def start(self, *, profile: str, library: str) -> None:
        """The magic and the header record."""
        self._write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def register_schema(
        self, name: str, encoding: str, data: bytes, *, id: int | None = None, written: bool = False
    ) -> int:
        """A new schema, written into the open chunk; returns its id (``id``, else the next free one).

        ``written``: its record is already in the file (inside a chunk copied whole), so it is only
        listed in the summary.
        """
        sid = self._next_id(self._schemas) if id is None else self._free(self._schemas, id, "schema")
        schema = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        if not written:
            schema.write(self._chunk.records)
            self._maybe_close_chunk()
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str],
        *,
        id: int | None = None,
        written: bool = False,
    ) -> int:
        """A new channel, written into the open chunk; returns its id (``id``, else the next free one).

        ``written``: as for :meth:`register_schema`.
        """
        channel = Channel(
            id=self._next_id(self._channels) if id is None else self._free(self._channels, id, "channel"),
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self._channels.append(channel)
        if not written:
            channel.write(self._chunk.records)
            self._maybe_close_chunk()
        return channel.id

    @staticmethod
    def _next_id(records: list) -> int:
        return max((r.id for r in records), default=0) + 1

    @staticmethod
    def _free(records: list, id: int, what: str) -> int:
        """``id``, checked unused: two records under one id would make the file unreadable."""
        if any(r.id == id for r in records):
            raise ValueError(f"{what} id {id} is taken")
        return id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes | memoryview, publish_time: int, sequence: int = 0
    ) -> None:
        """One message into the open chunk; a chunk over ``chunk_size`` goes to the pool."""
        chunk = self._chunk
        if chunk.messages == 0:
            chunk.start_time = chunk.end_time = log_time
        else:
            chunk.start_time = min(chunk.start_time, log_time)
            chunk.end_time = max(chunk.end_time, log_time)
        self._count(channel_id, log_time, 1)
        chunk.index.setdefault(channel_id, []).append((log_time, chunk.records.count))
        chunk.messages += 1
        Message(
            channel_id=channel_id,
            log_time=log_time,
            publish_time=publish_time,
            sequence=sequence,
            data=data,  # type: ignore[arg-type]  # mcap types it bytes; its RecordBuilder takes any buffer
        ).write(chunk.records)
        self._maybe_close_chunk()

    def _count(self, channel_id: int, log_time: int, n: int, end_time: int | None = None) -> None:
        """The statistics of ``n`` messages on ``channel_id`` between ``log_time`` and ``end_time``."""
        stats = self._stats
        end = log_time if end_time is None else end_time
        if stats.message_count == 0:
            stats.message_start_time, stats.message_end_time = log_time, end
        else:
            stats.message_start_time = min(stats.message_start_time, log_time)
            stats.message_end_time = max(stats.message_end_time, end)
        stats.message_count += n
        counts = stats.channel_message_counts
        counts[channel_id] = counts.get(channel_id, 0) + n

    def add_chunk(
        self,
        record: bytes | memoryview,
        *,
        compression: str,
        start_time: int,
        end_time: int,
        uncompressed_size: int,
        index: dict[int, list[tuple[int, int]]],
    ) -> None:
        """A chunk of another MCAP, copied as it is (``record``: its chunk record's body), after
        every chunk filled so far; then its message index records, as for a chunk of ours.

        The caller has checked that its schema and channel ids are the ones this file uses for them
        and registers those defined inside it with ``written=True``.
        """
        self._close_chunk()
        self._drain()
        if self._chunk.records.count:  # schemas and channels its messages need, with no message yet
            self._write(self._chunk.records.end())
            self._chunk = _OpenChunk()
        start = self._write(Opcode.CHUNK.to_bytes(1, "little") + len(record).to_bytes(8, "little"))
        self._write(record)
        for channel_id, entries in index.items():
            times = [t for t, _ in entries]
            self._count(channel_id, min(times), len(entries), max(times))
        # the body holds 40 bytes of fixed fields and the compression's name beside the records
        records_size = len(record) - 40 - len(compression.encode())
        self._write_indexes(
            start, 9 + len(record), index, start_time, end_time, compression, records_size, uncompressed_size
        )

    def _maybe_close_chunk(self) -> None:
        if self._chunk.records.count > self._chunk_size:  # over the size, as mcap's Writer
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Hand the open chunk to the pool (or compress it here) and start a new one."""
        chunk = self._chunk
        if chunk.messages == 0:
            return  # schemas and channels alone wait for the next message's chunk
        self._chunk = _OpenChunk()
        data = chunk.records.end()
        compressed: Future[tuple[int, bytes]]
        if self._pool is None:
            compressed = Future()
            compressed.set_result(self._crc_and_compress(data))
        else:
            compressed = self._pool.submit(self._crc_and_compress, data)
        self._pending.append(_FullChunk(chunk.index, chunk.start_time, chunk.end_time, len(data), compressed))
        while len(self._pending) > self._threads:
            self._write_chunk(self._pending.popleft())

    def _crc_and_compress(self, data: bytes) -> tuple[int, bytes]:
        """On a pool thread: the chunk's CRC (zlib releases the GIL too) and its compressed bytes."""
        return zlib.crc32(data), self._compress(data)

    def _drain(self) -> None:
        while self._pending:
            self._write_chunk(self._pending.popleft())

    def _write_chunk(self, full: _FullChunk) -> None:
        """The chunk record, then its message index records; remembers its chunk index."""
        crc, data = full.compressed.result()
        start, length = self._write_record(
            Chunk(
                compression=self._name,
                data=data,
                message_start_time=full.start_time,
                message_end_time=full.end_time,
                uncompressed_crc=crc,
                uncompressed_size=full.size,
            )
        )
        self._write_indexes(
            start, length, full.index, full.start_time, full.end_time, self._name, len(data), full.size
        )

    def _write_indexes(
        self,
        start: int,
        length: int,
        index: dict[int, list[tuple[int, int]]],
        start_time: int,
        end_time: int,
        compression: str,
        compressed_size: int,
        uncompressed_size: int,
    ) -> None:
        """The message index records of the chunk just written at ``start``; remembers its chunk index."""
        builder = RecordBuilder()
        offsets = {}
        for channel_id, entries in index.items():
            offsets[channel_id] = self._offset + builder.count
            MessageIndex(channel_id=channel_id, records=entries).write(builder)
        index_length = builder.count
        self._write(builder.end())
        self._stats.chunk_count += 1
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_time,
                message_end_time=end_time,
                chunk_start_offset=start,
                chunk_length=length,
                message_index_offsets=offsets,
                message_index_length=index_length,
                compression=compression,
                compressed_size=compressed_size,
                uncompressed_size=uncompressed_size,
            )
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record outside the chunks (after every chunk filled so far)."""
        self._drain()
        offset, length = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._stats.metadata_count += 1

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        """An attachment record outside the chunks (after every chunk filled so far)."""
        self._drain()
        offset, length = self._write_record(
            Attachment(
                create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
            )
        )
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._stats.attachment_count += 1

    # ---------------------------------------------------------------------------------- the summary
    def finish(self) -> None:
        """The last chunk, the data end, the summary and the footer; then the threads stop."""
        try:
            self._close_chunk()
            self._drain()
            if self._chunk.records.count:
                # schemas or channels registered after the last message: plain data-section records
                self._write(self._chunk.records.end())
            self._write_record(DataEnd(data_section_crc=0))
            self._write_summary()
        finally:
            self.close()

    def _write_summary(self) -> None:
        summary_start = self._offset
        builder = RecordBuilder()
        self._stats.schema_count = len(self._schemas)
        self._stats.channel_count = len(self._channels)
        groups: list[tuple[Opcode, list]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        offsets = []
        for opcode, records in groups:
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=builder.count - group_start,
                )
            )
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        self._write(summary)
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=0).write(
            footer
        )
        tail = footer.end()[:-4]  # the footer up to its CRC field, which the CRC covers
        crc = zlib.crc32(tail, zlib.crc32(summary))
        self._write(tail + crc.to_bytes(4, "little"))
        self._write(MAGIC)

    def close(self) -> None:
        """Stop the compression threads; chunks not yet written are dropped (``finish`` writes them)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending.clear()
