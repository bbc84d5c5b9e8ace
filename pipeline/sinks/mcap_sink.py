"""MCAP sink: every input record copied byte for byte, plus ``<topic>/labelled`` channels.

The file is written by ``pipeline/sinks/mcap_writer.py`` (mcap's records, a compression level,
chunks compressed on worker threads). Schemas and channels are registered in the order they first
appear, so their ids are renumbered; their names, encodings, metadata and bytes are kept. Messages
keep their log time, publish time, sequence and bytes. Each labelled message follows its source
message with the same times; with a ``color_table`` it also carries each point's class colour
(``pipeline/colors.py``), and an ``entropy`` field when the scan has one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.colors import color_fields
from pipeline.errors import LogError
from pipeline.sinks.atomic import AtomicFile
from pipeline.sinks.base import LabelledScan
from pipeline.sinks.mcap_writer import ChunkedWriter, check_compression
from pipeline.sources.records import (
    AttachmentRecord,
    ChannelInfo,
    MessageRecord,
    MetadataRecord,
    Record,
)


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
    ):
        check_compression(compression, compression_level)  # before the file: a bad level leaves nothing
        self.path = Path(path)
        self._file = AtomicFile(self.path, overwrite)
        self._writer = ChunkedWriter(
            self._file.file,
            compression=compression,
            level=compression_level,
            chunk_size=chunk_size,
            threads=compress_threads,
        )
        self._writer.start(profile=profile, library=library)
        self._schemas: dict[int, int] = {}
        self._channels: dict[int, int] = {}
        self._labelled: dict[int, int] = {}
        self._topics: set[str] = set()
        self._labelled_topics: set[str] = set()
        self.topic_name = topic_name
        self.labelled_topics: dict[str, str] = {}
        self.messages = 0
        self.color_table = color_table  # (256, 3) uint8: labelled clouds carry class colours; None: not

    def _schema_id(self, ch: ChannelInfo) -> int:
        if ch.schema is None:
            return 0
        sid = self._schemas.get(ch.schema.id)
        if sid is None:
            sid = self._writer.register_schema(ch.schema.name, ch.schema.encoding, ch.schema.data)
            self._schemas[ch.schema.id] = sid
        return sid

    def _channel_id(self, ch: ChannelInfo) -> int:
        cid = self._channels.get(ch.id)
        if cid is None:
            if ch.topic in self._labelled_topics:
                raise LogError(
                    f"input topic {ch.topic} has the name of a labelled output topic; "
                    "choose another --labelled-suffix"
                )
            cid = self._writer.register_channel(
                ch.topic, ch.message_encoding, self._schema_id(ch), dict(ch.metadata)
            )
            self._channels[ch.id] = cid
            self._topics.add(ch.topic)
        return cid

    def copy(self, record: Record) -> None:
        if isinstance(record, MessageRecord):
            self._writer.add_message(
                self._channel_id(record.channel),
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            self.messages += 1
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
            cid = self._writer.register_channel(
                topic, ch.message_encoding, self._schema_id(ch), dict(ch.metadata)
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
