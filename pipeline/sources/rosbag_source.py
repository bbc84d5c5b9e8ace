"""ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap storage), read through rosbags.

Bags are mapped onto the MCAP ROS profiles: a ROS 1 bag gives ``ros1`` channels with ``ros1msg``
schemas (the bag's own message definitions), a ROS 2 bag ``cdr`` channels with ``ros2msg``/``ros2idl``
schemas (embedded definitions, else generated from rosbags' type store for known types).
Messages come in time order, with log time = publish time = the bag's receive time.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

from pipeline.errors import CorruptLogError, LogError
from pipeline.records import ChannelInfo, MessageRecord, Record, SchemaInfo
from pipeline.sources.base import ClosingSource
from pipeline.sources.containers import SALVAGE_HINT
from pipeline.typestore import ros2_msgdef


def connection_msgdef(conn: Any) -> tuple[str, str]:
    """(format 'msg' or 'idl', definition text) of a rosbags connection.

    rosbags >= 0.10 wraps the definition in a ``MessageDefinition`` (format + data); 0.9.23 (what
    ouster-sdk pins) stores the text alone, always in msg syntax.
    """
    md = conn.msgdef
    if isinstance(md, str):
        return "msg", md
    fmt = getattr(md.format, "name", str(md.format)).lower()
    return ("idl" if "idl" in fmt else "msg"), md.data


def ros1_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/PointCloud2`` -> ``sensor_msgs/PointCloud2`` (the ROS 1 spelling)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 and parts[1] == "msg" else msgtype


class _BagReader(Protocol):
    """What the sources use of rosbags' ROS 1 and ROS 2 bag readers (connections are rosbags')."""

    @property
    def message_count(self) -> int: ...

    @property
    def connections(self) -> list[Any]: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def messages(self) -> Iterator[tuple[Any, int, bytes]]: ...


class _BagSource(ClosingSource):
    """A bag read through a rosbags reader: opening, reading and closing shared by both ROS versions."""

    container = ""
    profile = ""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._reader: _BagReader | None = None
        self._stale: list[_BagReader] = []  # readers replaced by _reader_for_this_thread, closed by close()
        self._count = 0
        self._total = 0
        self._channels: dict[int, ChannelInfo] = {}
        self.library = ""
        self.notes: list[str] = []  # what was worked around, said once by the caller
        self._shadow: Path | None = None

    def _wrap(self, exc: Exception, when: str) -> LogError:
        msg = " ".join(str(exc).split()) or exc.__class__.__name__
        if when == "open":
            if self.container == "ros1-bag":
                return CorruptLogError(
                    f"{self.path}: cannot open ros1-bag: {msg}; its index is damaged or missing "
                    "(a truncated bag?)",
                    where="bag index",
                    hint="rerun with --salvage to read its chunks in file order up to the damage",
                )
            if any(self.path.glob("*.mcap")):
                return CorruptLogError(
                    f"{self.path}: cannot open ros2-bag: {msg}",
                    where="bag storage",
                    hint="rerun with --salvage to stream its MCAP storage file up to the damage",
                )
            return LogError(f"{self.path}: cannot open {self.container}: {msg}")
        where = f"message {self._count + 1} of {self._total}"
        return CorruptLogError(
            f"{self.path}: {self.container} breaks at {where}: {msg}",
            where=where,
            hint=SALVAGE_HINT,
        )

    def progress(self) -> float | None:
        return self._count / self._total if self._total else None

    def close(self) -> None:
        for reader in self._stale:
            # closing a stale reader must not mask the real error, whatever it raises
            with contextlib.suppress(Exception):
                reader.close()
        self._stale = []
        if self._reader is not None:
            # closing a broken bag must not mask the real error, whatever the reader raises
            with contextlib.suppress(Exception):
                self._reader.close()
            self._reader = None
        if self._shadow is not None:
            import shutil

            shutil.rmtree(self._shadow, ignore_errors=True)
            self._shadow = None

    def _open(self, reader_class: Callable[[Path], _BagReader]) -> None:
        """Open the bag with rosbags' reader; a failure becomes a typed, one-line error."""
        try:
            reader = self._reader = reader_class(self._shadow or self.path)
            reader.open()
        except Exception as exc:
            self.close()
            raise self._wrap(exc, "open") from exc
        self._total = reader.message_count
        self._reader_class = reader_class
        if self.container == "ros2-bag":
            self._read_empty_formats_as_cdr(reader)
        self._opened_in = threading.get_ident()

    def _read_empty_formats_as_cdr(self, reader: _BagReader) -> None:
        """Pair storage connections with an empty serialization_format (see ``ros2_metadata``); noted once."""
        from pipeline.sources.ros2_metadata import read_empty_storage_formats_as_cdr, storage_note

        topics = read_empty_storage_formats_as_cdr(reader)
        note = storage_note(self.path, topics) if topics else ""
        if note and note not in self.notes:
            self.notes.append(note)

    def _opened(self) -> _BagReader:
        """The open reader; ``LogError`` once the source is closed."""
        if self._reader is None:
            raise LogError(f"{self.path}: the bag is closed")
        return self._reader

    def _reader_for_this_thread(self) -> _BagReader:
        """The reader, reopened when read from another thread than the one that opened it.

        rosbags 0.9.23 (pinned by the ouster extra) keeps a sqlite3 connection that refuses use from
        another thread, and the label job reads on its own thread; reopening gives the same
        connections in the same order.
        """
        if self._opened_in != threading.get_ident() and self.container == "ros2-bag":
            if self._reader is not None:
                self._stale.append(self._reader)  # closed by close(), from the thread that opened it
            self._reader = None
            self._open(self._reader_class)
        return self._opened()

    def records(self) -> Iterator[Record]:
        """Every message in time order, with its channel."""
        it = self._reader_for_this_thread().messages()
        while True:
            try:
                conn, timestamp, data = next(it)
            except StopIteration:
                return
            except Exception as exc:
                raise self._wrap(exc, "read") from exc
            self._count += 1
            yield MessageRecord(self._channels[conn.id], int(timestamp), int(timestamp), 0, data)


class Ros1BagSource(_BagSource):
    """A ROS 1 bag (format 2.0), opened read-only."""

    container = "ros1-bag"
    profile = "ros1"

    def __init__(self, path: str | Path):
        super().__init__(Path(path))
        from rosbags.rosbag1 import Reader

        self._open(Reader)
        schemas: dict[tuple[str, str], SchemaInfo] = {}
        for c in self._opened().connections:
            name = ros1_type_name(c.msgtype)
            text = connection_msgdef(c)[1]
            key = (name, text)
            if key not in schemas:
                schemas[key] = SchemaInfo(len(schemas) + 1, name, "ros1msg", text.encode())
            meta = {}
            if getattr(c.ext, "callerid", None):
                meta["callerid"] = str(c.ext.callerid)
            if getattr(c.ext, "latching", None) is not None:
                meta["latching"] = "true" if c.ext.latching else "false"
            meta["md5sum"] = c.digest
            self._channels[c.id] = ChannelInfo(c.id, c.topic, "ros1", schemas[key], meta)


class Ros2BagSource(_BagSource):
    """A ROS 2 bag folder (metadata.yaml + sqlite3 or mcap storage files), opened read-only."""

    container = "ros2-bag"
    profile = "ros2"

    def __init__(self, path: str | Path):
        super().__init__(Path(path))
        from rosbags.rosbag2 import Reader

        from pipeline.sources.ros2_metadata import shadow_if_quirky

        self._shadow, self.notes = shadow_if_quirky(self.path)
        self._open(Reader)
        schemas: dict[tuple[str, str], SchemaInfo] = {}
        for c in self._opened().connections:
            fmt, text = connection_msgdef(c)
            if fmt == "idl":
                enc = "ros2idl"
            else:
                enc = "ros2msg"
                if not text:
                    text = ros2_msgdef(c.msgtype)
                    enc = "ros2msg" if text else ""
            key = (c.msgtype, text)
            if key not in schemas:
                schemas[key] = SchemaInfo(len(schemas) + 1, c.msgtype, enc, text.encode())
            self._channels[c.id] = ChannelInfo(c.id, c.topic, c.ext.serialization_format, schemas[key], {})
