"""What every source yields, in log order: messages, metadata records and attachments."""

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


Record = MessageRecord | MetadataRecord | AttachmentRecord
