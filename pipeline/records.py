"""What every source yields, in log order: messages, metadata records and attachments.

The records are the contract between the readers (``pipeline.sources``, and ``pipeline.packets``,
which turns packet messages into cloud records), the cloud builders (``pipeline.pointcloud``) and
the writers (``pipeline.sinks``); they live apart from all of them so that none imports another.

An MCAP source asked for them (``McapSource.records(chunks=True)``) also yields each chunk whole, as a
:class:`ChunkRecord` just before the messages read from it, so that an MCAP sink can copy the
chunk's compressed bytes instead of compressing its messages again.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SchemaInfo:
    """A message schema as MCAP stores it (ROS bags are mapped onto the ROS profiles)."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    """A topic with its message encoding and schema (``schema`` is None for schemaless channels)."""

    id: int
    topic: str
    message_encoding: str
    schema: SchemaInfo | None
    metadata: dict[str, str] = field(default_factory=dict, hash=False, compare=False)

    @property
    def schema_name(self) -> str:
        return self.schema.name if self.schema else ""


@dataclass(frozen=True)
class MessageRecord:
    """One message: its channel, times, sequence and the original bytes (never modified)."""

    channel: ChannelInfo
    log_time: int
    publish_time: int
    sequence: int
    data: bytes | memoryview
    chunk: ChunkRecord | None = field(default=None, compare=False, repr=False)  # the chunk it was read from


@dataclass(frozen=True, eq=False)
class ChunkRecord:
    """One MCAP chunk as the input stores it, checked whole (decompressed to its declared size, CRC
    matched, every record parsed) before it is yielded.

    ``record`` is the chunk record's body as in the file (its opcode and length not included);
    ``index`` maps each channel id to its messages' (log time, offset in the uncompressed records),
    which is what the message index records after a chunk carry. ``schemas`` and ``channels`` are
    those whose records are inside it; ``message_channels`` every channel its messages are on.
    """

    record: bytes | memoryview
    compression: str
    start_time: int
    end_time: int
    uncompressed_size: int
    index: dict[int, list[tuple[int, int]]]
    schemas: tuple[SchemaInfo, ...]
    channels: tuple[ChannelInfo, ...]
    message_channels: tuple[ChannelInfo, ...]

    @property
    def messages(self) -> int:
        return sum(len(v) for v in self.index.values())


@dataclass(frozen=True)
class MetadataRecord:
    name: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class AttachmentRecord:
    log_time: int
    create_time: int
    name: str
    media_type: str
    data: bytes | memoryview


Record = MessageRecord | MetadataRecord | AttachmentRecord | ChunkRecord
