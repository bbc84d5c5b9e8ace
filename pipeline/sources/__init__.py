"""Log sources: MCAP (read as a stream), ROS 1 bags and ROS 2 bag folders (through rosbags)."""

from pipeline.records import (
    AttachmentRecord,
    ChannelInfo,
    MessageRecord,
    MetadataRecord,
    Record,
    SchemaInfo,
)
from pipeline.sources.base import Source
from pipeline.sources.containers import detect_container
from pipeline.sources.factory import open_source

__all__ = [
    "AttachmentRecord",
    "ChannelInfo",
    "MessageRecord",
    "MetadataRecord",
    "Record",
    "SchemaInfo",
    "Source",
    "detect_container",
    "open_source",
]
