"""MCAP sink: every input record copied byte for byte, plus ``<topic>/labelled`` channels.

The file is written by ``pipeline/sinks/mcap_writer.py`` (mcap's records, a compression level,
chunks compressed on worker threads). Schemas and channels keep their names, encodings, metadata
and bytes. With ``keep_ids`` (an MCAP input) they also keep their ids, and the labelled channels
(and the schema of clouds assembled from packets) get ids above every id the input's summary
lists; an input id that one of ours took after all (a file without a summary) is renumbered.
Without ``keep_ids`` (bags) ids are numbered in the order of first appearance. Messages keep
their log time, publish time, sequence and bytes. Each labelled message follows its source
message with the same times; with a ``color_table`` it also carries each point's class colour
(``pipeline/colors.py``), and an ``entropy`` field when the scan has one.

A whole input chunk (``ChunkRecord``, from ``McapSource.records(chunks=True)``) in the output's
compression whose ids are all kept is copied as it is, compressed bytes and CRC included, and its
messages are not written again: the job then compresses only its labelled clouds, which go into
chunks of their own right after the input chunk they were read from. Any other chunk's messages
are written one by one into our chunks, as without it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.errors import LogError
from pipeline.pointcloud.colors import color_fields
from pipeline.records import (
    AttachmentRecord,
    ChannelInfo,
    ChunkRecord,
    MessageRecord,
    MetadataRecord,
    Record,
    SchemaInfo,
)
from pipeline.sinks.atomic import open_output
from pipeline.sinks.base import LabelledScan
from pipeline.sinks.mcap_writer import ChunkedWriter, check_compression


class _Ids:
    """Input ids of schemas or channels -> the output's ids.

    ``keep``: an input id (>= 0) is kept unless one of our own records took it first; every other
    record gets the next id above all ids seen or ``reserved`` (those the input's summary lists).
    """

    def __init__(self, *, keep: bool, reserved: frozenset[int] = frozenset(), what: str):
        self.keep = keep
        self.map: dict[int, int] = {}
        self.ours: set[int] = set()
        self.high = max(reserved, default=0) if keep else 0
        self.what = what

    def kept(self, input_id: int) -> bool:
        """Would ``input_id`` be written as itself (already, or once it is first registered)?"""
        if not self.keep:
            return False
        out = self.map.get(input_id)
        if out is not None:
            return out == input_id
        return input_id >= 0 and input_id not in self.ours

    def assign(self, input_id: int) -> int:
        """The output id for an input record seen for the first time."""
        if self.kept(input_id):
            out = input_id
            self.high = max(self.high, input_id)
        else:
            out = self.fresh()
        self.map[input_id] = out
        return out

    def fresh(self) -> int:
        """An id for a record of ours (a labelled channel, an assembled cloud's schema)."""
        self.high += 1
        if self.high > 0xFFFF:
            raise LogError(f"the output would need more than 65535 {self.what} ids")
        self.ours.add(self.high)
        return self.high


def labelled_suffix(suffix: str) -> Callable[[str], str]:
    """The topic naming rule: ``/points`` + ``/labelled`` -> ``/points/labelled``."""
    return lambda topic: topic.rstrip("/") + suffix


DEFAULT_TOPIC_NAME = labelled_suffix("/labelled")


class McapSink:
    """Writes an MCAP at ``path`` atomically; nothing appears there unless :meth:`commit` runs."""

    def __init__(
        self,
        path: str | Path,
        *,
        profile: str,
        library: str,
        compression: str = "zstd",
        compression_level: int | None = None,
        compress_threads: int | None = None,
        overwrite: bool = False,
        topic_name: Callable[[str], str] = DEFAULT_TOPIC_NAME,
        chunk_size: int = 4 * 1024 * 1024,
        color_table: np.ndarray | None = None,
        keep_ids: bool = False,
        reserved_ids: tuple[frozenset[int], frozenset[int]] = (frozenset(), frozenset()),
    ):
        check_compression(compression, compression_level)  # before the file: a bad level leaves nothing
        self.path = Path(path)
        self._file = open_output(path, overwrite)  # a URL string: a multipart upload
        try:  # the sink aborts its output from here on; until it exists, this does
            self._writer = ChunkedWriter(
                self._file.file,
                compression=compression,
                level=compression_level,
                chunk_size=chunk_size,
                threads=compress_threads,
            )
            self._writer.start(profile=profile, library=library)
        except BaseException:
            if hasattr(self, "_writer"):
                self._writer.close()  # its compression threads, if any started
            self._file.abort()
            raise
        self._schemas = _Ids(keep=keep_ids, reserved=reserved_ids[0], what="schema")
        self._channels = _Ids(keep=keep_ids, reserved=reserved_ids[1], what="channel")
        self._labelled: dict[int, int] = {}
        self._copied: ChunkRecord | None = None  # the input chunk last copied whole
        self._topics: set[str] = set()
        self._labelled_topics: set[str] = set()
        self.topic_name = topic_name
        self.labelled_topics: dict[str, str] = {}
        self.messages = 0
        self.color_table = color_table  # (256, 3) uint8: labelled clouds carry class colours; None: not

    def _schema_id(self, ch: ChannelInfo) -> int:
        if ch.schema is None:
            return 0
        sid = self._schemas.map.get(ch.schema.id)
        return self._register_schema(ch.schema) if sid is None else sid

    def _register_schema(self, schema: SchemaInfo, *, written: bool = False) -> int:
        sid = self._schemas.assign(schema.id)
        self._writer.register_schema(schema.name, schema.encoding, schema.data, id=sid, written=written)
        return sid

    def _channel_id(self, ch: ChannelInfo) -> int:
        cid = self._channels.map.get(ch.id)
        if cid is None:
            cid = self._register_channel(ch)
        return cid

    def _register_channel(self, ch: ChannelInfo, *, written: bool = False) -> int:
        if ch.topic in self._labelled_topics:
            raise LogError(
                f"input topic {ch.topic} has the name of a labelled output topic; "
                "choose another --labelled-suffix"
            )
        sid = self._schema_id(ch)
        cid = self._channels.assign(ch.id)
        self._writer.register_channel(
            ch.topic, ch.message_encoding, sid, dict(ch.metadata), id=cid, written=written
        )
        self._topics.add(ch.topic)
        return cid

    def _copy_chunk(self, chunk: ChunkRecord) -> bool:
        """Copy an input chunk whole when it is in our compression and keeps every id; else False."""
        if chunk.compression != self._writer.chunk_compression:
            return False
        inside = {s.id for s in chunk.schemas}
        schemas = {s.id: s for c in (*chunk.channels, *chunk.message_channels) if (s := c.schema) is not None}
        if not all(self._schemas.kept(i) for i in (*inside, *schemas)):
            return False
        if not all(self._channels.kept(c.id) for c in (*chunk.channels, *chunk.message_channels)):
            return False
        # records the chunk's messages need from outside it: written first, into the data section
        for sid, schema in schemas.items():
            if sid not in inside and sid not in self._schemas.map:
                self._register_schema(schema)
        defined = {c.id for c in chunk.channels}
        for ch in chunk.message_channels:
            if ch.id not in defined and ch.id not in self._channels.map:
                self._register_channel(ch)
        for schema in chunk.schemas:  # already in the chunk: listed in the summary only
            if schema.id not in self._schemas.map:
                self._register_schema(schema, written=True)
        for ch in chunk.channels:
            if ch.id not in self._channels.map:
                self._register_channel(ch, written=True)
        self._writer.add_chunk(
            chunk.record,
            compression=chunk.compression,
            start_time=chunk.start_time,
            end_time=chunk.end_time,
            uncompressed_size=chunk.uncompressed_size,
            index=chunk.index,
        )
        self.messages += chunk.messages
        return True

    def copy(self, record: Record) -> None:
        if isinstance(record, MessageRecord):
            if record.chunk is not None and record.chunk is self._copied:
                return  # written with its chunk
            self._writer.add_message(
                self._channel_id(record.channel),
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            self.messages += 1
        elif isinstance(record, ChunkRecord):
            self._copied = record if self._copy_chunk(record) else None
        elif isinstance(record, MetadataRecord):
            self._writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, AttachmentRecord):
            self._writer.add_attachment(
                record.create_time,
                record.log_time,
                record.name,
                record.media_type,
                bytes(record.data),
            )

    def add_scan(self, scan: LabelledScan) -> None:
        ch = scan.record.channel
        cid = self._labelled.get(ch.id)
        if cid is None:
            topic = self.topic_name(ch.topic)
            if topic in self._topics:
                raise LogError(
                    f"labelled topic {topic} already exists in the input; choose another --labelled-suffix"
                )
            cid = self._channels.fresh()
            self._writer.register_channel(
                topic, ch.message_encoding, self._schema_id(ch), dict(ch.metadata), id=cid
            )
            self._labelled[ch.id] = cid
            self._labelled_topics.add(topic)
            self.labelled_topics[ch.topic] = topic
        extra = []
        if self.color_table is not None:
            extra += color_fields(scan.codec.kind, scan.labels, self.color_table)
        if scan.entropy is not None:
            extra.append(("entropy", np.asarray(scan.entropy, dtype=np.float32)))
        data = scan.codec.encode(scan.cloud, scan.labels, scan.scores, extra)
        self._writer.add_message(
            cid, scan.record.log_time, data, scan.record.publish_time, scan.record.sequence
        )
        self.messages += 1

    def commit(self, metadata: dict[str, str]) -> None:
        self._writer.add_metadata("harpnext", dict(metadata))
        self._writer.finish()
        self._file.commit()

    def abort(self) -> None:
        self._writer.close()
        self._file.abort()
