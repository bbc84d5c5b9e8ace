"""MCAP read as a stream: records in file order, no index needed, every byte bounds-checked.

The summary section (after Data End) is not read, so unindexed and summary-less files work. A
truncated or corrupt file raises :class:`CorruptLogError` naming the byte offset and the record
where reading broke; everything yielded before that point is complete and intact.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Metadata, Schema

from pipeline.errors import CorruptLogError, LogError
from pipeline.sources.containers import MCAP_MAGIC, SALVAGE_HINT
from pipeline.sources.records import (
    AttachmentRecord,
    ChannelInfo,
    MessageRecord,
    MetadataRecord,
    Record,
    SchemaInfo,
)

_OPNAMES = {int(op): op.name.lower() for op in Opcode}


def _opname(op: int) -> str:
    return _OPNAMES.get(op, f"unknown (opcode 0x{op:02x})")


def _parse(cls, body: memoryview):
    return cls.read(ReadDataStream(BytesIO(body)))


class McapSource:
    """One MCAP file, opened read-only and read front to back exactly once."""

    container = "mcap"

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._f = open(self.path, "rb")  # noqa: SIM115 - held open until close(); read-only, never modified
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror or exc}") from exc
        self._size = os.fstat(self._f.fileno()).st_size
        self._messages = 0
        self._schemas: dict[int, SchemaInfo] = {}
        self._channels: dict[int, ChannelInfo] = {}
        magic = self._f.read(8)
        if magic != MCAP_MAGIC:
            self._f.close()
            raise LogError(f"{self.path}: not an MCAP file (bad magic)")
        op, body, start = self._next_record()
        if op != Opcode.HEADER:
            self._f.close()
            raise CorruptLogError(
                f"{self.path}: first record at byte {start} is {_opname(op)}, not a header",
                where=f"byte {start}",
            )
        header = _parse(Header, body)
        self.profile, self.library = header.profile, header.library
        self._done = False

    # ----------------------------------------------------------------------------------------- helpers
    def _broken(self, what: str, offset: int) -> CorruptLogError:
        where = f"byte {offset} of {self._size}"
        return CorruptLogError(
            f"{self.path}: {what} at {where}, after {self._messages} complete messages",
            where=where,
            hint=SALVAGE_HINT,
        )

    def _next_record(self) -> tuple[int, memoryview, int]:
        start = self._f.tell()
        head = self._f.read(9)
        if len(head) < 9:
            what = (
                "file ends without a data-end record (truncated)" if not head else "truncated record header"
            )
            raise self._broken(what, start)
        op, length = struct.unpack("<BQ", head)
        if start + 9 + length > self._size:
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

    def __enter__(self) -> McapSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ reading
    def records(self) -> Iterator[Record]:
        """Messages, metadata and attachments of the data section, in file order."""
        if self._done:
            raise RuntimeError("an MCAP source is read once")
        self._done = True
        while True:
            op, body, start = self._next_record()
            if op == Opcode.DATA_END or op == Opcode.FOOTER:
                return
            try:
                if op == Opcode.CHUNK:
                    for rec in self._chunk(body, start):
                        self._messages += 1
                        yield rec
                elif op == Opcode.MESSAGE:
                    rec = self._message(body, start)
                    self._messages += 1
                    yield rec
                elif op == Opcode.SCHEMA:
                    self._schema(_parse(Schema, body))
                elif op == Opcode.CHANNEL:
                    self._channel(_parse(Channel, body), start)
                elif op == Opcode.METADATA:
                    m = _parse(Metadata, body)
                    yield MetadataRecord(m.name, dict(m.metadata))
                elif op == Opcode.ATTACHMENT:
                    yield self._attachment(body, start)
                # message indexes, chunk indexes, statistics and unknown records carry no data
            except CorruptLogError:
                raise
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                raise self._broken(
                    f"unreadable {_opname(op)} record ({exc.__class__.__name__}: {exc})", start
                ) from exc

    def _schema(self, s: Schema) -> None:
        self._schemas[s.id] = SchemaInfo(s.id, s.name, s.encoding, bytes(s.data))

    def _channel(self, c: Channel, start: int) -> None:
        schema = None
        if c.schema_id != 0:
            schema = self._schemas.get(c.schema_id)
            if schema is None:
                raise self._broken(f"channel {c.topic!r} refers to unknown schema {c.schema_id}", start)
        self._channels[c.id] = ChannelInfo(c.id, c.topic, c.message_encoding, schema, dict(c.metadata))

    def _message(self, body: memoryview, start: int) -> MessageRecord:
        if len(body) < 22:
            raise self._broken("message record shorter than its fixed fields", start)
        channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        channel = self._channels.get(channel_id)
        if channel is None:
            raise self._broken(f"message on unknown channel {channel_id}", start)
        return MessageRecord(channel, log_time, publish_time, sequence, body[22:])

    def _attachment(self, body: memoryview, start: int) -> AttachmentRecord:
        a = _parse(Attachment, body)
        crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        if crc and zlib.crc32(body[:-4]) != crc:
            raise self._broken(f"attachment {a.name!r} fails its CRC", start)
        return AttachmentRecord(a.log_time, a.create_time, a.name, a.media_type, a.data)

    def _chunk(self, body: memoryview, start: int) -> Iterator[Record]:
        _, _, usize, ucrc = struct.unpack_from("<QQQI", body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32 : 32 + clen]).decode()
        (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
        payload = body[40 + clen : 40 + clen + rlen]
        if len(payload) != rlen:
            raise self._broken("chunk records run past the chunk", start)
        try:
            if compression == "zstd":
                import zstandard

                data = zstandard.ZstdDecompressor().decompress(payload, max_output_size=usize)
            elif compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(payload)
            elif compression == "":
                data = payload
            else:
                raise LogError(
                    f"{self.path}: chunk at byte {start} uses unsupported compression {compression!r}"
                )
        except LogError:
            raise
        except Exception as exc:
            raise self._broken(f"chunk does not decompress ({exc})", start) from exc
        if len(data) != usize:
            raise self._broken(f"chunk decompresses to {len(data)} bytes, {usize} declared", start)
        if ucrc and zlib.crc32(data) != ucrc:
            raise self._broken("chunk fails its CRC", start)
        mv = memoryview(data)
        pos, records = 0, []
        while pos < len(mv):
            if pos + 9 > len(mv):
                raise self._broken("truncated record inside chunk", start)
            op, length = struct.unpack_from("<BQ", mv, pos)
            body_ = mv[pos + 9 : pos + 9 + length]
            if len(body_) != length:
                raise self._broken(f"{_opname(op)} record runs past the end of its chunk", start)
            pos += 9 + length
            if op == Opcode.MESSAGE:
                records.append(self._message(body_, start))
            elif op == Opcode.SCHEMA:
                self._schema(_parse(Schema, body_))
            elif op == Opcode.CHANNEL:
                self._channel(_parse(Channel, body_), start)
        # a chunk is yielded only once it parsed whole, so a damaged chunk yields nothing
        yield from records
