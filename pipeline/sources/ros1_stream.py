"""A ROS 1 bag read front to back without its index: the ``--salvage`` path for damaged bags.

rosbags reads a bag through the index at its end, so a truncated bag cannot be opened. This reader
walks the records from the start (bag header, chunks holding connection and message records),
yields messages in file order, and raises :class:`CorruptLogError` at the first incomplete or
undecodable record, after every complete message before it.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from pathlib import Path

from pipeline.errors import CorruptLogError, LogError
from pipeline.sources.containers import ROS1_MAGIC, SALVAGE_HINT
from pipeline.sources.records import ChannelInfo, MessageRecord, Record, SchemaInfo
from pipeline.sources.rosbag_source import ros1_type_name

OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7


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


def _records(buf: memoryview) -> Iterator[tuple[int, dict[str, bytes], memoryview, int]]:
    """(op, header fields, data, offset) for each complete record of ``buf``."""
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
        if "op" not in header:
            raise ValueError("record without an op field")
        yield header["op"][0], header, buf[pos : pos + dlen], start
        pos += dlen


class Ros1BagStreamSource:
    """A ROS 1 bag read sequentially (file order); used by ``--salvage`` when the index is damaged."""

    container = "ros1-bag"
    profile = "ros1"
    library = ""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:  # read-only; bags this reader sees are small enough
                self._data = f.read()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror or exc}") from exc
        if not self._data.startswith(ROS1_MAGIC):
            raise LogError(f"{self.path}: not a ROS 1 bag (bad magic)")
        self._size = len(self._data)
        self._pos = len(ROS1_MAGIC)
        self._channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[tuple[str, str], SchemaInfo] = {}
        self._messages = 0

    def _broken(self, what: str, offset: int) -> CorruptLogError:
        where = f"byte {offset} of {self._size}"
        return CorruptLogError(
            f"{self.path}: {what} at {where}, after {self._messages} complete messages",
            where=where,
            hint=SALVAGE_HINT,
        )

    def progress(self) -> float | None:
        return self._pos / max(self._size, 1)

    def close(self) -> None:
        self._data = b""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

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
        try:
            if comp == "none":
                raw = data
            elif comp == "bz2":
                raw = bz2.decompress(data)
            elif comp == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(data)
            else:
                raise LogError(f"{self.path}: chunk at byte {offset} uses unsupported compression {comp!r}")
        except LogError:
            raise
        except Exception as exc:
            raise self._broken(f"chunk does not decompress ({exc})", offset) from exc
        if len(raw) != size:
            raise self._broken(f"chunk holds {len(raw)} bytes, {size} declared", offset)
        return memoryview(raw)

    def records(self) -> Iterator[Record]:
        buf = memoryview(self._data)
        base = self._pos
        try:
            for op, header, data, start in _records(buf[base:]):
                offset = base + start
                self._pos = offset
                if op == OP_CHUNK:
                    batch = []
                    try:
                        inner = list(_records(self._chunk_payload(header, data, offset)))
                    except EOFError:
                        raise ValueError("truncated record inside a chunk") from None
                    for iop, ih, idata, _ in inner:
                        if iop == OP_CONNECTION:
                            self._connection(ih, idata)
                        elif iop == OP_MSG_DATA:
                            conn = struct.unpack("<I", ih["conn"])[0]
                            if conn not in self._channels:
                                raise ValueError(f"message on unknown connection {conn}")
                            sec, nsec = struct.unpack("<II", ih["time"])
                            t = sec * 1_000_000_000 + nsec
                            batch.append(MessageRecord(self._channels[conn], t, t, 0, bytes(idata)))
                    for rec in batch:  # a chunk is yielded only once it parsed whole
                        self._messages += 1
                        yield rec
                elif op == OP_CONNECTION:
                    self._connection(header, data)
        except EOFError as exc:
            raise self._broken("truncated record", base + exc.args[0]) from None
        except (ValueError, KeyError, struct.error, UnicodeDecodeError) as exc:
            raise self._broken(f"unreadable record ({exc})", self._pos) from exc
        self._pos = self._size
