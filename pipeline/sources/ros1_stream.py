"""A ROS 1 bag read front to back without its index: the ``--salvage`` path for damaged bags.

rosbags reads a bag through the index at its end, so a truncated bag cannot be opened. This reader
walks the records from the start (bag header, chunks holding connection and message records) and
yields messages in file order. At a damaged record it does not stop: it scans forward for the next
offset where a valid record starts (a header of ``name=value`` fields that parses exactly, holds an
``op=`` field and is followed by data that fits the file; a chunk must decompress to its declared
size), records the skipped region in ``damage`` (with the message count from the index records
that follow a lost chunk) and goes on. The file is memory-mapped, not read into memory.
"""

from __future__ import annotations

import bz2
import contextlib
import mmap
import re
import struct
from collections.abc import Iterator
from pathlib import Path

from pipeline.errors import CorruptLogError, LogError
from pipeline.records import ChannelInfo, MessageRecord, Record, SchemaInfo
from pipeline.sources.base import ClosingSource
from pipeline.sources.containers import ROS1_MAGIC
from pipeline.sources.damage import Damage, add_damage, damaged_record
from pipeline.sources.rosbag_source import ros1_type_name

OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_OPS = frozenset((OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION))
# A record start: a header length below 16 MiB, then a first field of under 256 bytes whose name is
# lower case and ends in '='. Zero-width, so that overlapping candidates are all tried.
_CANDIDATE = re.compile(rb"(?=[\x00-\xff]{3}\x00[\x00-\xff]\x00\x00\x00[a-z_]{1,20}=)", re.DOTALL)


def _fields(blob: memoryview) -> dict[str, bytes]:
    out, pos = {}, 0
    while pos < len(blob):
        if pos + 4 > len(blob):
            raise ValueError("header field length cut short")
        (size,) = struct.unpack_from("<I", blob, pos)
        pos += 4
        if pos + size > len(blob):
            raise ValueError("header field runs past its header")
        name, sep, value = bytes(blob[pos : pos + size]).partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        out[name.decode()] = value
        pos += size
    return out


def _records(
    buf: memoryview, *, once: bool = False
) -> Iterator[tuple[int, dict[str, bytes], memoryview, int]]:
    """(op, header fields, data, offset) for each complete record of ``buf``.

    With ``once``, only the first record, with its total length in place of its offset.
    """
    pos = 0
    while pos < len(buf):
        start = pos
        if pos + 4 > len(buf):
            raise EOFError(start)
        (hlen,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if pos + hlen + 4 > len(buf):
            raise EOFError(start)
        header = _fields(buf[pos : pos + hlen])
        pos += hlen
        (dlen,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if pos + dlen > len(buf):
            raise EOFError(start)
        if len(header.get("op", b"")) != 1:
            raise ValueError("record without a one-byte op field")
        if once:
            yield header["op"][0], header, buf[pos : pos + dlen], pos + dlen - start
            return
        yield header["op"][0], header, buf[pos : pos + dlen], start
        pos += dlen


class Ros1BagStreamSource(ClosingSource):
    """A ROS 1 bag read sequentially (file order); used by ``--salvage`` when the index is damaged."""

    container = "ros1-bag"
    profile = "ros1"
    library = ""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:  # read-only; mapped, so a large bag is not read whole
                self._data: bytes | mmap.mmap = (
                    mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if f.seek(0, 2) else b""
                )
        except (OSError, ValueError) as exc:
            raise LogError(f"{self.path}: cannot open: {getattr(exc, 'strerror', None) or exc}") from exc
        if self._data[: len(ROS1_MAGIC)] != ROS1_MAGIC:
            self.close()
            raise LogError(f"{self.path}: not a ROS 1 bag (bad magic)")
        self._size = len(self._data)
        self._pos = len(ROS1_MAGIC)
        self._channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[tuple[str, str], SchemaInfo] = {}
        self._messages = 0
        self.damage: list[Damage] = []
        # Connection records repeated in the index section: adopted for messages whose own
        # connection record was in a lost chunk.
        self._spare: dict[int, tuple[dict[str, bytes], memoryview]] = {}
        self._read_index_connections()

    def _read_index_connections(self) -> None:
        """The connections of the index section the bag header points at; nothing if damaged."""
        buf = memoryview(self._data)
        try:
            op, header, _, _ = next(_records(buf[self._pos :], once=True))
            if op != OP_BAG_HEADER:
                return
            (index_pos,) = struct.unpack("<Q", header["index_pos"])
            if not self._pos < index_pos < self._size:
                return
            for iop, ih, idata, _ in _records(buf[index_pos:]):
                if iop == OP_CONNECTION:
                    self._spare[struct.unpack("<I", ih["conn"])[0]] = (ih, idata)
        except (EOFError, ValueError, KeyError, struct.error, StopIteration):
            return

    def _broken(self, what: str, offset: int) -> CorruptLogError:
        return damaged_record(self.path, what, offset, self._size, self._messages)

    def progress(self) -> float | None:
        return self._pos / max(self._size, 1)

    def close(self) -> None:
        data, self._data = self._data, b""
        if isinstance(data, mmap.mmap):
            with contextlib.suppress(BufferError):  # a generator still holds a view; the map goes with it
                data.close()

    def _connection(self, header: dict[str, bytes], data: memoryview) -> None:
        conn = struct.unpack("<I", header["conn"])[0]
        if conn in self._channels:
            return
        info = _fields(data)
        name = ros1_type_name(info["type"].decode())
        msgdef = info.get("message_definition", b"").decode()
        key = (name, msgdef)
        if key not in self._schemas:
            self._schemas[key] = SchemaInfo(len(self._schemas) + 1, name, "ros1msg", msgdef.encode())
        meta = {"md5sum": info.get("md5sum", b"").decode()}
        if info.get("callerid"):
            meta["callerid"] = info["callerid"].decode()
        if info.get("latching") not in (None, b""):
            meta["latching"] = "true" if info["latching"] not in (b"0", b"false") else "false"
        topic = header["topic"].decode()
        self._channels[conn] = ChannelInfo(
            conn, topic if topic.startswith("/") else "/" + topic, "ros1", self._schemas[key], meta
        )

    def _chunk_payload(self, header: dict[str, bytes], data: memoryview, offset: int) -> memoryview:
        comp = header.get("compression", b"none").decode()
        size = struct.unpack("<I", header["size"])[0]
        raw: bytes | memoryview
        try:
            if comp == "none":
                raw = data
            elif comp == "bz2":
                dec = bz2.BZ2Decompressor()
                raw = dec.decompress(data)
                if not dec.eof or dec.unused_data:
                    raise ValueError("the chunk's data is not exactly one bz2 stream")
            elif comp == "lz4":
                import lz4.frame

                ldec = lz4.frame.LZ4FrameDecompressor()
                raw = ldec.decompress(data)
                if not ldec.eof or ldec.unused_data:
                    raise ValueError("the chunk's data is not exactly one lz4 frame")
            else:
                raise LogError(f"{self.path}: chunk at byte {offset} uses unsupported compression {comp!r}")
        except LogError:
            raise
        except Exception as exc:
            raise self._broken(f"chunk does not decompress ({exc})", offset) from exc
        if len(raw) != size:
            raise self._broken(f"chunk holds {len(raw)} bytes, {size} declared", offset)
        return memoryview(raw)

    def _chunk_records(self, header: dict[str, bytes], data: memoryview, offset: int) -> list[MessageRecord]:
        """The messages of one chunk, only if the whole chunk parses."""
        batch = []
        try:
            inner = list(_records(self._chunk_payload(header, data, offset)))
        except EOFError:
            raise ValueError("truncated record inside a chunk") from None
        for iop, ih, idata, _ in inner:
            if iop == OP_CONNECTION:
                self._connection(ih, idata)
            elif iop == OP_MSG_DATA:
                batch.append(self._message(ih, idata))
        return batch

    def _message(self, header: dict[str, bytes], data: memoryview) -> MessageRecord:
        conn = struct.unpack("<I", header["conn"])[0]
        if conn not in self._channels and conn in self._spare:
            self._connection(*self._spare[conn])
        if conn not in self._channels:
            raise ValueError(f"message on unknown connection {conn}")
        sec, nsec = struct.unpack("<II", header["time"])
        t = sec * 1_000_000_000 + nsec
        return MessageRecord(self._channels[conn], t, t, 0, bytes(data))

    def _plausible(self, buf: memoryview, pos: int) -> bool:
        try:
            op, header, data, _ = next(_records(buf[pos:], once=True))
        except (EOFError, ValueError, KeyError, UnicodeDecodeError, struct.error, StopIteration):
            return False
        if op not in _OPS:
            return False
        if op == OP_CHUNK:
            try:
                self._chunk_payload(header, data, pos)
            except (CorruptLogError, LogError, KeyError, struct.error, UnicodeDecodeError):
                return False
        return True

    def _resync(self, buf: memoryview, start: int, what: str) -> int | None:
        """Skip the damage at ``start``: the offset of the next valid record, None if none is left."""
        resume = None
        for m in _CANDIDATE.finditer(self._data, start + 1):
            if self._plausible(buf, m.start()):
                resume = m.start()
                break
        add_damage(self.damage, start, self._size if resume is None else resume, what)
        return resume

    def records(self) -> Iterator[Record]:
        """Messages in file order; damaged regions skipped and listed in ``damage``."""
        buf = memoryview(self._data)
        pos = self._pos
        counting = False  # index records right after a lost chunk count its messages
        while pos < self._size:
            self._pos = pos
            batch: list[MessageRecord] = []
            try:
                op, header, data, length = next(_records(buf[pos:], once=True))
                if op == OP_CHUNK:
                    batch = self._chunk_records(header, data, pos)
                elif op == OP_CONNECTION:
                    self._connection(header, data)
                elif op == OP_MSG_DATA:  # outside a chunk: resynchronised inside a lost chunk's records
                    batch = [self._message(header, data)]
                elif op == OP_INDEX_DATA and counting and self.damage:
                    self.damage[-1].add_lost(struct.unpack("<I", header["count"])[0])
            except EOFError:
                what = "truncated record"
            except (ValueError, KeyError, struct.error, UnicodeDecodeError, CorruptLogError) as exc:
                what = f"unreadable record ({getattr(exc, 'reason', None) or exc})"
            else:
                if op in (OP_CHUNK, OP_MSG_DATA):
                    counting = False
                pos += length
                for rec in batch:  # a chunk is yielded only once it parsed whole
                    self._messages += 1
                    yield rec
                continue
            resume = self._resync(buf, pos, what)
            counting = True
            if resume is None:
                break
            pos = resume
        self._pos = self._size
