"""Log sources: MCAP (read as a stream), ROS 1 bags and ROS 2 bag folders (through rosbags)."""
from pipeline.sources.base import Source, detect_container, open_source
from pipeline.sources.records import AttachmentRecord, ChannelInfo, MessageRecord, MetadataRecord, Record, SchemaInfo

__all__ = ["Source", "open_source", "detect_container", "Record", "MessageRecord", "MetadataRecord",
           "AttachmentRecord", "ChannelInfo", "SchemaInfo"]
