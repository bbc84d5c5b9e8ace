"""MCAP read as a stream: records in file order, no index needed, every byte bounds-checked.

The summary section (after Data End) is not read, so unindexed and summary-less files work. A
truncated or corrupt file raises :class:`CorruptLogError` naming the byte offset and the record
where reading broke; everything yielded before that point is complete and intact.

With ``salvage=True`` the reader instead skips a damaged region and resynchronises, like
``mcap recover``: it scans forward for the next offset where a plausible record starts (a known
opcode and a length that fits the file, followed by another such record or the end) and goes on from
there; a chunk is only used if it decompresses to its declared size and its CRC checks. The skipped
regions are listed in ``damage`` (bytes and, from the message index records that follow a lost
chunk, messages).
"""

from __future__ import annotations

import mmap
import os
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from io import BytesIO
from pathlib import Path
from typing import BinaryIO, TypeVar

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Metadata, Schema

from pipeline.errors import CorruptLogError, LogError
from pipeline.records import (
    AttachmentRecord,
    ChannelInfo,
    ChunkRecord,
    MessageRecord,
    MetadataRecord,
    Record,
    SchemaInfo,
)
from pipeline.sources.base import ClosingSource
from pipeline.sources.containers import MCAP_MAGIC
from pipeline.sources.damage import Damage, add_damage, damaged_record

_OPNAMES = {int(op): op.name.lower() for op in Opcode}


def _opname(op: int) -> str:
    return _OPNAMES.get(op, f"unknown (opcode 0x{op:02x})")


_R = TypeVar("_R", Attachment, Channel, Header, Metadata, Schema)


def _parse(cls: type[_R], body: memoryview) -> _R:
    """One record of type ``cls`` from its body (mcap's record readers are untyped)."""
    record: _R = cls.read(ReadDataStream(BytesIO(body)))
    return record


# Opcodes a record of the data or summary section may carry (header excluded: it comes once, first).
_KNOWN = frozenset(int(op) for op in Opcode if op != Opcode.HEADER)
# A record start: opcode 0x02..0x0f and a little-endian u64 length below 2**40 (top 3 bytes zero).
# Zero-width, so that overlapping candidates are all tried.
_CANDIDATE = re.compile(rb"(?=[\x02-\x0f][\x00-\xff]{5}\x00\x00\x00)", re.DOTALL)
_FIXED_LENGTH = {int(Opcode.DATA_END): 4, int(Opcode.FOOTER): 20}


#: largest chunk decompressed in one call (the frame records its size); larger ones are streamed
ONE_SHOT_MAX = 256 << 20


def _zstd_bounded(payload: memoryview, limit: int) -> bytes:
    """Decompress a zstd chunk, stopping one byte past ``limit``.

    Streamed in 1 MiB reads, so that a damaged (huge) declared size never allocates by itself.
    """
    import zstandard

    out, total = [], 0
    with zstandard.ZstdDecompressor().stream_reader(bytes(payload)) as reader:
        while total <= limit:
            block = reader.read(min(1 << 20, limit - total + 1))
            if not block:
                break
            out.append(block)
            total += len(block)
    return b"".join(out)


def _zstd_chunk(payload: memoryview, declared: int) -> bytes:
    """A zstd chunk's records, in one call when its frame records the chunk's declared size.

    The writers' one-shot compressors record the content size in the frame header; when it agrees
    with the chunk's declared size and is at most ``ONE_SHOT_MAX``, zstd decompresses straight into
    a buffer of that size (1.4-1.8x faster than the streamed reads on 2 MB chunks, and neither the
    input nor the output is copied again). Anything else (no recorded size, a disagreement, a huge
    claim) takes the bounded streamed path, so a damaged size still never allocates by itself; a
    frame that does not fill its recorded size raises, as a damaged chunk should.
    """
    import zstandard

    size = zstandard.frame_content_size(payload)
    if size == declared and 0 <= size <= ONE_SHOT_MAX:
        return zstandard.ZstdDecompressor().decompress(payload)
    return _zstd_bounded(payload, declared)


def _size(f: BinaryIO) -> int:
    """The size of an open file: from the file system, else by seeking to its end (streams)."""
    try:
        return os.fstat(f.fileno()).st_size
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both
        size = f.seek(0, os.SEEK_END)
        f.seek(0)
        return size


class McapSource(ClosingSource):
    """One MCAP file, opened read-only and read front to back exactly once."""

    container = "mcap"

    def __init__(self, path: str | Path, *, salvage: bool = False, file: BinaryIO | None = None):
        """``file``: an open seekable binary file to read instead of opening ``path`` (which then only
        names it), e.g. an object-store input read from one streamed GET (``pipeline.object_store``); it
        is closed with the source. Salvaging needs a local file (it maps the file to scan it)."""
        self.path = Path(path)
        self.salvage = salvage
        self.damage: list[Damage] = []
        if file is not None and salvage:
            raise ValueError("salvaging reads a local file, not a stream")
        try:
            self._f = file or open(self.path, "rb")  # noqa: SIM115 - held open until close(); read-only
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror or exc}") from exc
        self._size = _size(self._f)
        self._messages = 0
        self._schemas: dict[int, SchemaInfo] = {}
        self._channels: dict[int, ChannelInfo] = {}
        magic = self._f.read(8)
        if magic != MCAP_MAGIC:
            self._f.close()
            raise LogError(f"{self.path}: not an MCAP file (bad magic)")
        try:
            op, body, start = self._next_record()
            if op != Opcode.HEADER:
                raise CorruptLogError(
                    f"{self.path}: first record at byte {start} is {_opname(op)}, not a header",
                    where=f"byte {start}",
                )
            try:
                header = _parse(Header, body)
            except (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError) as exc:
                raise self._broken(f"unreadable header record ({exc.__class__.__name__}: {exc})", 8) from exc
        except BaseException:
            self._f.close()
            raise
        self.profile, self.library = header.profile, header.library
        self._done = False
        # Schemas and channels repeated in the summary section: a salvaging reader adopts them for
        # messages whose own channel record was in a lost chunk.
        self._spare_schemas: dict[int, Schema] = {}
        self._spare_channels: dict[int, Channel] = {}
        if salvage:
            self.summary_ids()  # reads the summary's schemas and channels once

    # ----------------------------------------------------------------------------------------- helpers
    def _broken(self, what: str, offset: int) -> CorruptLogError:
        return damaged_record(self.path, what, offset, self._size, self._messages)

    def _next_record(self) -> tuple[int, memoryview, int]:
        start = self._f.tell()
        head = self._f.read(9)
        if len(head) < 9:
            what = (
                "file ends without a data-end record (truncated)" if not head else "truncated record header"
            )
            raise self._broken(what, start)
        op, length = struct.unpack("<BQ", head)
        if length > self._size - start - 9:
            raise self._broken(
                f"truncated {_opname(op)} record ({length} bytes declared, {self._size - start - 9} left)",
                start,
            )
        body = self._f.read(length)
        if len(body) != length:
            raise self._broken(f"short read in {_opname(op)} record", start)
        return op, memoryview(body), start

    def progress(self) -> float | None:
        try:
            return min(self._f.tell() / max(self._size, 1), 1.0)
        except ValueError:  # closed
            return 1.0

    def close(self) -> None:
        self._f.close()

    # ------------------------------------------------------------------------------------------ reading
    def records(self, *, chunks: bool = False) -> Iterator[Record]:
        """Messages, metadata and attachments of the data section, in file order.

        ``chunks``: each chunk is also yielded whole (a ``ChunkRecord``) just before its messages,
        which then refer to it (``MessageRecord.chunk``); the MCAP sink copies such chunks as they are.
        """
        if self._done:
            raise RuntimeError("an MCAP source is read once")
        self._done = True
        self._whole_chunks = chunks
        while True:
            start = self._f.tell()
            try:
                op, body, start = self._next_record()
                if op == Opcode.DATA_END or op == Opcode.FOOTER:
                    return
                if op == Opcode.MESSAGE_INDEX and self.damage and self._counting:
                    self._count_lost(body)
                batch = self._read(op, body, start)
            except CorruptLogError as exc:
                if not self.salvage:
                    raise
                if not self._resync(start, getattr(exc, "reason", exc.message)):
                    return
                continue
            if op in (Opcode.CHUNK, Opcode.MESSAGE):
                self._counting = False
            for rec in batch:
                if isinstance(rec, MessageRecord):
                    self._messages += 1
                yield rec

    def _read(self, op: int, body: memoryview, start: int) -> list[Record]:
        """The records one top-level record gives; CorruptLogError if it does not parse."""
        try:
            if op == Opcode.CHUNK:
                return self._chunk(body, start)
            if op == Opcode.MESSAGE:
                return [self._message(body, start)]
            if op == Opcode.SCHEMA:
                self._schema(_parse(Schema, body))
            elif op == Opcode.CHANNEL:
                self._channel(_parse(Channel, body), start)
            elif op == Opcode.METADATA:
                m = _parse(Metadata, body)
                return [MetadataRecord(m.name, dict(m.metadata))]
            elif op == Opcode.ATTACHMENT:
                return [self._attachment(body, start)]
            # message indexes, chunk indexes, statistics and unknown records carry no data
            return []
        except CorruptLogError:
            raise
        except (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError) as exc:
            raise self._broken(
                f"unreadable {_opname(op)} record ({exc.__class__.__name__}: {exc})", start
            ) from exc

    # ----------------------------------------------------------------------------------------- salvage
    _counting = False
    _whole_chunks = False

    def _read_summary_channels(self) -> None:
        """Schemas and channels of the summary section, when the footer leads to one; else nothing."""
        footer_at = self._size - 8 - 29
        if footer_at <= 8:
            return
        try:
            self._f.seek(footer_at)
            tail = self._f.read(37)
            op, length, summary_start = struct.unpack_from("<BQQ", tail, 0)
            if op != Opcode.FOOTER or length != 20 or tail[29:] != MCAP_MAGIC:
                return
            if not 8 < summary_start < footer_at:
                return
            self._f.seek(summary_start)
            data = memoryview(self._f.read(footer_at - summary_start))
            pos = 0
            while pos + 9 <= len(data):
                op, length = struct.unpack_from("<BQ", data, pos)
                body = data[pos + 9 : pos + 9 + length]
                if len(body) != length:
                    return
                if op == Opcode.SCHEMA:
                    schema = _parse(Schema, body)
                    self._spare_schemas[schema.id] = schema
                elif op == Opcode.CHANNEL:
                    channel = _parse(Channel, body)
                    self._spare_channels[channel.id] = channel
                pos += 9 + length
        except (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError, OSError):
            return  # a damaged summary adds nothing; the data section is read as it is

    def _adopt(self, channel_id: int, start: int) -> ChannelInfo | None:
        """The summary's channel ``channel_id`` (and its schema), for a message whose chunk was lost."""
        c = self._spare_channels.get(channel_id)
        if c is None:
            return None
        self._channel(c, start)
        return self._channels[channel_id]

    def _count_lost(self, body: memoryview) -> None:
        """A message index right after a lost chunk says how many messages that chunk held."""
        if len(body) >= 6:
            (n,) = struct.unpack_from("<I", body, 2)
            if n == len(body) - 6 and n % 16 == 0:
                self.damage[-1].add_lost(n // 16)

    def _known_channel(self, channel_id: int) -> bool:
        return channel_id in self._channels or channel_id in self._spare_channels

    def _plausible(self, mm: mmap.mmap, pos: int, depth: int = 2) -> bool:
        """Does a record start at ``pos`` (and, ``depth`` deep, the records after it)?"""
        if pos == self._size - 8 and mm[pos:] == MCAP_MAGIC:  # the closing magic after the footer
            return True
        if pos + 9 > self._size:
            return False
        op, length = struct.unpack_from("<BQ", mm, pos)
        if op not in _KNOWN or length > self._size - pos - 9:
            return False
        if op in _FIXED_LENGTH and length != _FIXED_LENGTH[op]:
            return False
        if op == Opcode.MESSAGE and (
            length < 22 or not self._known_channel(struct.unpack_from("<H", mm, pos + 9)[0])
        ):
            return False
        end = pos + 9 + length
        return depth <= 1 or end == self._size or self._plausible(mm, end, depth - 1)

    def _resync(self, start: int, what: str) -> bool:
        """Skip the damage at ``start``: seek to the next plausible record; False if none is left."""
        resume = None
        if self._size > start + 1:
            with mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                for m in _CANDIDATE.finditer(mm, start + 1):
                    if self._plausible(mm, m.start()):
                        resume = m.start()
                        break
        add_damage(self.damage, start, self._size if resume is None else resume, what)
        self._counting = True
        if resume is None:
            return False
        self._f.seek(resume)
        return True

    def _schema(self, s: Schema) -> None:
        self._schemas[s.id] = SchemaInfo(s.id, s.name, s.encoding, bytes(s.data))

    def _channel(self, c: Channel, start: int) -> None:
        schema = None
        if c.schema_id != 0:
            if self.salvage and c.schema_id not in self._schemas and c.schema_id in self._spare_schemas:
                self._schema(self._spare_schemas[c.schema_id])  # its schema record was in a lost chunk
            schema = self._schemas.get(c.schema_id)
            if schema is None:
                raise self._broken(f"channel {c.topic!r} refers to unknown schema {c.schema_id}", start)
        self._channels[c.id] = ChannelInfo(c.id, c.topic, c.message_encoding, schema, dict(c.metadata))

    def _message(self, body: memoryview, start: int) -> MessageRecord:
        if len(body) < 22:
            raise self._broken("message record shorter than its fixed fields", start)
        channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        channel = self._channels.get(channel_id) or (self._adopt(channel_id, start) if self.salvage else None)
        if channel is None:
            raise self._broken(f"message on unknown channel {channel_id}", start)
        return MessageRecord(channel, log_time, publish_time, sequence, body[22:])

    def summary_ids(self) -> tuple[frozenset[int], frozenset[int]]:
        """The schema and channel ids the summary section lists (none when the file has no summary
        or a damaged one): an MCAP sink keeping the input's ids numbers its own above them."""
        if self._summary_ids is None:
            resume = self._f.tell()
            self._read_summary_channels()  # its records are only adopted when salvaging
            self._summary_ids = (frozenset(self._spare_schemas), frozenset(self._spare_channels))
            self._f.seek(resume)
        return self._summary_ids

    _summary_ids: tuple[frozenset[int], frozenset[int]] | None = None

    def _attachment(self, body: memoryview, start: int) -> AttachmentRecord:
        a = _parse(Attachment, body)
        crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        if crc and zlib.crc32(body[:-4]) != crc:
            raise self._broken(f"attachment {a.name!r} fails its CRC", start)
        return AttachmentRecord(a.log_time, a.create_time, a.name, a.media_type, a.data)

    def _chunk(self, body: memoryview, start: int) -> list[Record]:
        """The messages of one chunk record (preceded by the chunk itself when yielding whole chunks).

        A chunk gives its records only once it decompressed, checked and parsed whole, so a damaged
        chunk gives nothing.
        """
        compression, usize, data = self._chunk_data(body, start)
        content = self._chunk_content(data, start)
        if not self._whole_chunks:
            return [*content.messages]
        start_time, end_time = struct.unpack_from("<QQ", body, 0)
        used = {m.channel.id: m.channel for m in content.messages}
        whole = ChunkRecord(
            body,
            compression,
            start_time,
            end_time,
            usize,
            content.index,
            tuple(content.schemas),
            tuple(content.channels),
            tuple(used.values()),
        )
        return [whole, *(replace(m, chunk=whole) for m in content.messages)]

    def _chunk_data(self, body: memoryview, start: int) -> tuple[str, int, memoryview]:
        """(compression, uncompressed size, records) of a chunk record, its size and CRC checked."""
        _, _, usize, ucrc = struct.unpack_from("<QQQI", body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32 : 32 + clen]).decode()
        (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
        payload = body[40 + clen : 40 + clen + rlen]
        if len(payload) != rlen:
            raise self._broken("chunk records run past the chunk", start)
        if 40 + clen + rlen != len(body):
            raise self._broken(f"chunk record is {len(body)} bytes, its fields {40 + clen + rlen}", start)
        data = self._decompress(compression, payload, usize, start)
        if len(data) != usize:
            raise self._broken(f"chunk decompresses to {len(data)} bytes, {usize} declared", start)
        if ucrc and zlib.crc32(data) != ucrc:
            raise self._broken("chunk fails its CRC", start)
        return compression, usize, memoryview(data)

    def _decompress(
        self, compression: str, payload: memoryview, usize: int, start: int
    ) -> bytes | memoryview:
        """A chunk's records; ``LogError`` for a compression MCAP does not name, damage if it fails."""
        try:
            if compression == "zstd":
                return _zstd_chunk(payload, usize)
            if compression == "lz4":
                import lz4.frame

                return lz4.frame.decompress(payload)
            if compression == "":
                return payload
        except Exception as exc:
            raise self._broken(f"chunk does not decompress ({exc})", start) from exc
        raise LogError(f"{self.path}: chunk at byte {start} uses unsupported compression {compression!r}")

    def _chunk_content(self, mv: memoryview, start: int) -> _ChunkContent:
        """A chunk's records: its messages (indexed by channel) and the schemas and channels it defines."""
        content = _ChunkContent()
        pos = 0
        while pos < len(mv):
            if pos + 9 > len(mv):
                raise self._broken("truncated record inside chunk", start)
            op, length = struct.unpack_from("<BQ", mv, pos)
            body = mv[pos + 9 : pos + 9 + length]
            if len(body) != length:
                raise self._broken(f"{_opname(op)} record runs past the end of its chunk", start)
            if op == Opcode.MESSAGE:
                msg = self._message(body, start)
                content.messages.append(msg)
                content.index.setdefault(msg.channel.id, []).append((msg.log_time, pos))
            elif op == Opcode.SCHEMA:
                schema = _parse(Schema, body)
                self._schema(schema)
                content.schemas.append(self._schemas[schema.id])
            elif op == Opcode.CHANNEL:
                channel = _parse(Channel, body)
                self._channel(channel, start)
                content.channels.append(self._channels[channel.id])
            pos += 9 + length
        return content


@dataclass
class _ChunkContent:
    """What one chunk's records held: messages, their index (channel -> (log time, offset)), definitions."""

    messages: list[MessageRecord] = field(default_factory=list)
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    schemas: list[SchemaInfo] = field(default_factory=list)
    channels: list[ChannelInfo] = field(default_factory=list)
