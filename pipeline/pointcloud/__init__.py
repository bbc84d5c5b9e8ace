"""Point clouds as the logs carry them: decoding, field rules, and the messages we build.

``codec`` lays numpy dtypes over ROS PointCloud2 and foxglove.PointCloud messages (and encodes the
labelled copy back); ``message`` builds the PointCloud2 messages (ROS 1 or ROS 2) of the clouds we
make from structured point arrays; ``colors`` holds the class colours and the per-point colour
fields (PCL ``rgb``, foxglove RGBA) that labelled clouds carry.
"""

from pipeline.pointcloud.codec import (
    FOXGLOVE_DATATYPES,
    FOXGLOVE_POINTCLOUD,
    INTENSITY_NAMES,
    ROS1_POINTCLOUD2,
    ROS2_POINTCLOUD2,
    ROS_DATATYPES,
    Cloud,
    CloudDecodeError,
    Codec,
    FoxgloveJsonCodec,
    FoxgloveProtobufCodec,
    PointCloud2Codec,
    PointField,
    codec_for,
    extra_layout,
    find_intensity,
    is_pointcloud_schema,
    labelled_bytes,
    labelled_layout,
    output_field_names,
    xyz_intensity,
)

__all__ = [
    "FOXGLOVE_DATATYPES",
    "FOXGLOVE_POINTCLOUD",
    "INTENSITY_NAMES",
    "ROS1_POINTCLOUD2",
    "ROS2_POINTCLOUD2",
    "ROS_DATATYPES",
    "Cloud",
    "CloudDecodeError",
    "Codec",
    "FoxgloveJsonCodec",
    "FoxgloveProtobufCodec",
    "PointCloud2Codec",
    "PointField",
    "codec_for",
    "extra_layout",
    "find_intensity",
    "is_pointcloud_schema",
    "labelled_bytes",
    "labelled_layout",
    "output_field_names",
    "xyz_intensity",
]
