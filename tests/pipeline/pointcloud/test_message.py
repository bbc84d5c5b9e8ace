"""The one PointCloud2 builder: fields from the dtype, ROS 1 and ROS 2 bytes the codec reads back."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.packets.messages import typestore as packet_typestore
from pipeline.pointcloud import PointCloud2Codec
from pipeline.pointcloud.message import (
    packed,
    point_fields,
    pointcloud2_cdr,
    pointcloud2_message,
    pointcloud2_schema,
)
from pipeline.typestore import ros_typestore, typestore

PADDED = np.dtype(
    {
        "names": ["x", "y", "z", "ring", "label"],
        "formats": ["<f4", "<f4", "<f4", "<u2", "u1"],
        "offsets": [0, 4, 8, 12, 16],
        "itemsize": 20,
    }
)


def _points(shape: tuple[int, ...]) -> np.ndarray:
    pts = np.zeros(shape, dtype=PADDED)
    n = int(np.prod(shape))
    pts["x"] = np.arange(n, dtype=np.float32).reshape(shape)
    pts["ring"] = (np.arange(n) % 7).reshape(shape)
    pts["label"] = (np.arange(n) % 3).reshape(shape)
    return pts


def test_point_fields_reads_names_offsets_and_ros_datatypes_off_the_dtype() -> None:
    assert point_fields(PADDED) == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("ring", 12, 4), ("label", 16, 2)]


@pytest.mark.parametrize("bad", [[("v", "<f4", (3,))], [("s", "S4")], [("b", ">f4")]])
def test_point_fields_refuses_what_a_point_field_cannot_say(bad: list[tuple]) -> None:
    with pytest.raises(ValueError, match="has no PointField datatype"):
        point_fields(np.dtype(bad))


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("shape", [(5,), (2, 3)])
def test_a_built_cloud_decodes_to_its_points_byte_for_byte(ros1: bool, shape: tuple[int, ...]) -> None:
    pts = _points(shape)
    data = pointcloud2_message(pts, frame_id="lidar", stamp_ns=1_700_000_000_123_456_789, ros1=ros1, seq=4)
    cloud = PointCloud2Codec(cdr=not ros1).decode(data)
    height, width = shape if len(shape) == 2 else (1, shape[0])
    assert (cloud.height, cloud.width, cloud.point_step) == (height, width, 20)
    assert cloud.frame_id == "lidar" and cloud.stamp_ns == 1_700_000_000_123_456_789
    assert cloud.field_names == ("x", "y", "z", "ring", "label")
    assert bytes(cloud.raw) == pts.tobytes()
    assert cloud.context.is_dense == (height == 1)  # organised clouds carry NaN for missing returns


def test_pointcloud2_cdr_packs_the_numeric_fields_and_drops_the_rest() -> None:
    pts = np.zeros(3, dtype=[("x", ">f4"), ("y", "<f4"), ("z", "<f4"), ("name", "S4"), ("v", "<f4", (2,))])
    pts["x"] = [1, 2, 3]
    cloud = PointCloud2Codec(cdr=True).decode(pointcloud2_cdr(pts, "f", 0))
    assert cloud.field_names == ("x", "y", "z") and cloud.point_step == 12
    np.testing.assert_array_equal(cloud.column("x"), [1, 2, 3])
    assert packed(pts).dtype == np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])


def test_schemas_name_the_type_in_each_ros_spelling() -> None:
    ros2, ros1 = pointcloud2_schema(), pointcloud2_schema(True, -1)
    assert (ros2.id, ros2.name, ros2.encoding) == (1, "sensor_msgs/msg/PointCloud2", "ros2msg")
    assert (ros1.id, ros1.name, ros1.encoding) == (-1, "sensor_msgs/PointCloud2", "ros1msg")
    assert b"PointField[] fields" in ros2.data and b"PointField[] fields" in ros1.data


def test_one_type_store_per_ros_release_shared_with_the_packet_decoders() -> None:
    assert typestore("ros2") is ros_typestore(False) is typestore()
    assert typestore("ros1") is ros_typestore(True) is not typestore("ros2")
    assert packet_typestore(True) is typestore("ros1")
    assert "velodyne_msgs/msg/VelodyneScan" in typestore("ros1").types
