"""The point-cloud codec against messages serialised by rosbags, genpy, protobuf and json."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.pointcloud import (
    CloudDecodeError,
    FoxgloveJsonCodec,
    FoxgloveProtobufCodec,
    PointCloud2Codec,
    codec_for,
    find_intensity,
    labelled_layout,
    xyz_intensity,
)
from tests.helpers.logs import LAYOUTS, Layout, _rosbags_cloud, foxglove_classes, make_cloud

TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
PC2 = "sensor_msgs/msg/PointCloud2"


def _ros_message(c, kind: str) -> bytes:
    if kind == "ros1":
        return bytes(TS1.serialize_ros1(_rosbags_cloud(TS1, c, 3, True), PC2))
    return bytes(TS2.serialize_cdr(_rosbags_cloud(TS2, c, 0, False), PC2, little_endian=(kind == "cdr-le")))


def _check_encoded_ros(decoded_msg, c, labels, scores):
    """The labelled message as rosbags reads it: old fields kept, label/score appended, bytes kept."""
    step = c.layout.point_step
    label_off, score_off, new_step = labelled_layout(type("C", (), {"point_step": step})())
    assert decoded_msg.point_step == new_step == (step + 1 + 3) // 4 * 4 + 4
    assert decoded_msg.row_step == new_step * c.width
    assert (decoded_msg.height, decoded_msg.width) == (c.height, c.width)
    names = [f.name for f in decoded_msg.fields]
    assert names == [f[0] for f in c.layout.fields] + ["label", "score"]
    lf, sf = decoded_msg.fields[-2], decoded_msg.fields[-1]
    assert (lf.offset, lf.datatype, lf.count) == (label_off, 2, 1)
    assert (sf.offset, sf.datatype, sf.count) == (score_off, 7, 1)
    data = np.asarray(decoded_msg.data, dtype=np.uint8).reshape(c.n, new_step)
    src = (
        np.frombuffer(c.data, np.uint8).reshape(c.height, c.row_step)[:, : c.width * step].reshape(c.n, step)
    )
    np.testing.assert_array_equal(data[:, :step], src)  # every original byte, padding included
    np.testing.assert_array_equal(data[:, label_off], labels)
    order = ">" if c.layout.bigendian else "<"
    np.testing.assert_array_equal(
        data[:, score_off : score_off + 4].copy().view(order + "f4").ravel(), scores
    )


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("kind", ["ros1", "cdr-le", "cdr-be"])
def test_pointcloud2_decode_and_encode_round_trip(layout, kind):
    c = make_cloud(layout, 96, seed=len(layout))
    raw = _ros_message(c, kind)
    codec = PointCloud2Codec(cdr=kind != "ros1")
    cloud = codec.decode(raw)
    assert cloud.grid.shape == (c.height, c.width)
    assert cloud.stamp_ns == c.stamp_ns and cloud.frame_id == "lidar"
    assert cloud.field_names == tuple(f[0] for f in c.layout.fields)
    # zero-copy: the structured view lies over the message's own bytes
    assert np.shares_memory(cloud.grid, np.frombuffer(raw, np.uint8))
    pts = xyz_intensity(cloud, find_intensity(cloud.field_names), 1.0)
    np.testing.assert_array_equal(pts[:, :3], c.xyz.astype(np.float32))
    if c.intensity is not None:
        np.testing.assert_array_equal(pts[:, 3], c.intensity.astype(np.float32))
    else:
        assert not pts[:, 3].any()
    labels = (np.arange(c.n) % 17).astype(np.uint8)
    labels[~np.isfinite(c.xyz).all(1)] = 255
    scores = np.linspace(0, 1, c.n, dtype=np.float32)
    out = codec.encode(cloud, labels, scores)
    if kind == "ros1":
        msg = TS1.deserialize_ros1(out, PC2)
        assert msg.header.seq == 3
    else:
        if kind == "cdr-be":
            assert out[:2] == b"\x00\x00"
        msg = TS2.deserialize_cdr(out, PC2)
    assert msg.header.frame_id == "lidar" and msg.is_bigendian == c.layout.bigendian
    _check_encoded_ros(msg, c, labels, scores)
    # our own decoder reads its output back too
    again = codec.decode(out)
    np.testing.assert_array_equal(again.column("label"), labels)
    np.testing.assert_array_equal(xyz_intensity(again, "x", 1.0)[:, :3], pts[:, :3])


def test_organised_cloud_keeps_row_major_order_despite_row_padding():
    c = make_cloud("organised", 40, seed=3)
    cloud = PointCloud2Codec(cdr=True).decode(_ros_message(c, "cdr-le"))
    assert cloud.organised and cloud.row_step == c.width * 28 + 12
    np.testing.assert_array_equal(cloud.column("x"), c.xyz[:, 0].astype(np.float32))
    assert cloud.grid["normal"].shape == (4, 10, 3)  # count=3 field kept as a sub-array


def test_foxglove_protobuf_round_trip():
    PointCloud, PackedElementField = foxglove_classes()
    c = make_cloud("padded", 50, seed=5)
    msg = PointCloud(frame_id="lidar", point_stride=32, data=c.data)
    msg.timestamp.seconds, msg.timestamp.nanos = 12, 345
    msg.pose.position.x = 1.5
    for name, t, off, _ in c.layout.fields:
        msg.fields.append(PackedElementField(name=name, offset=off, type={"f4": 7, "u2": 3}[t]))
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen = set()

    def add(fd):
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        seen.add(fd.name)
        fd.CopyToProto(fds.file.add())

    add(PointCloud.DESCRIPTOR.file)
    codec = codec_for("foxglove.PointCloud", "protobuf", fds.SerializeToString(), "protobuf")
    assert isinstance(codec, FoxgloveProtobufCodec)
    cloud = codec.decode(msg.SerializeToString())
    assert cloud.stamp_ns == 12_000_000_345 and cloud.num_points == 50
    np.testing.assert_array_equal(cloud.column("y"), c.xyz[:, 1].astype(np.float32))
    labels = np.full(50, 7, np.uint8)
    out = PointCloud.FromString(codec.encode(cloud, labels, np.full(50, 0.5, np.float32)))
    assert out.point_stride == 40 and out.pose.position.x == 1.5 and out.frame_id == "lidar"
    assert [(f.name, f.offset, f.type) for f in out.fields][-2:] == [
        ("label", 32, 1),
        ("score", 36, 7),
    ]
    data = np.frombuffer(out.data, np.uint8).reshape(50, 40)
    np.testing.assert_array_equal(data[:, :32], np.frombuffer(c.data, np.uint8).reshape(50, 32))
    assert (data[:, 32] == 7).all() and (data[:, 36:40].copy().view("<f4") == 0.5).all()


@pytest.mark.parametrize("type_names", [False, True])
def test_foxglove_json_round_trip(type_names):
    c = make_cloud("plain", 30, seed=6)
    names = {7: "FLOAT32"}
    msg = {
        "timestamp": {"sec": 1, "nsec": 2},
        "frame_id": "lidar",
        "point_stride": 16,
        "pose": {
            "position": {"x": 0, "y": 0, "z": 0},
            "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
        },
        "fields": [
            {"name": n, "offset": o, "type": names[7] if type_names else 7} for n, _, o, _ in c.layout.fields
        ],
        "data": base64.b64encode(c.data).decode(),
    }
    codec = FoxgloveJsonCodec()
    cloud = codec.decode(json.dumps(msg).encode())
    assert cloud.stamp_ns == 1_000_000_002
    np.testing.assert_array_equal(cloud.column("intensity"), c.intensity.astype(np.float32))
    out = json.loads(codec.encode(cloud, np.zeros(30, np.uint8), np.ones(30, np.float32)))
    assert out["point_stride"] == 24 and out["pose"] == msg["pose"]
    assert out["fields"][-2:] == [
        {"name": "label", "offset": 16, "type": 1},
        {"name": "score", "offset": 20, "type": 7},
    ]
    data = np.frombuffer(base64.b64decode(out["data"]), np.uint8).reshape(30, 24)
    np.testing.assert_array_equal(data[:, :16], np.frombuffer(c.data, np.uint8).reshape(30, 16))


def test_existing_label_field_gets_pred_names():
    lay = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("label", "u1", 12, 1)], 16)
    c = make_cloud(lay, 20, seed=1)
    codec = PointCloud2Codec(cdr=True)
    cloud = codec.decode(_ros_message(c, "cdr-le"))
    msg = TS2.deserialize_cdr(codec.encode(cloud, np.ones(20, np.uint8), np.ones(20, np.float32)), PC2)
    assert [f.name for f in msg.fields][-3:] == ["label", "label_pred", "score_pred"]


def test_empty_cloud_round_trip():
    c = make_cloud("plain", 0, seed=1)
    c.width = 0
    c.data = b""
    codec = PointCloud2Codec(cdr=True)
    cloud = codec.decode(_ros_message(c, "cdr-le"))
    assert cloud.num_points == 0 and xyz_intensity(cloud, "intensity", 1.0).shape == (0, 4)
    msg = TS2.deserialize_cdr(codec.encode(cloud, np.zeros(0, np.uint8), np.zeros(0, np.float32)), PC2)
    assert msg.width == 0 and len(msg.data) == 0 and msg.point_step == 24


@pytest.mark.parametrize("problem", ["no_x", "outside_step", "short_data", "bad_datatype", "truncated"])
def test_bad_clouds_raise_decode_error(problem):
    c = make_cloud(Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1)], 12), 10, nan_every=0)
    msg = _rosbags_cloud(TS2, c, 0, False)
    if problem == "no_x":
        msg.fields[0].name = "u"
    if problem == "outside_step":
        msg.fields[2].datatype = 8  # float64 at offset 8 does not fit in 12 bytes
    if problem == "short_data":
        msg.width = 20
    if problem == "bad_datatype":
        msg.fields[1].datatype = 42
    raw = bytes(TS2.serialize_cdr(msg, PC2))
    if problem == "truncated":
        raw = raw[:40]
    with pytest.raises(CloudDecodeError):
        PointCloud2Codec(cdr=True).decode(raw)


def test_codec_for_picks_by_type_and_encoding():
    assert isinstance(codec_for("sensor_msgs/msg/PointCloud2", "ros2msg", b"", "cdr"), PointCloud2Codec)
    assert codec_for("sensor_msgs/PointCloud2", "ros1msg", b"", "ros1").kind == "ros1"
    assert isinstance(codec_for("foxglove.PointCloud", "jsonschema", b"", "json"), FoxgloveJsonCodec)
    assert codec_for("std_msgs/msg/String", "ros2msg", b"", "cdr") is None
    assert codec_for("sensor_msgs/msg/PointCloud2", "ros2msg", b"", "json") is None
    with pytest.raises(CloudDecodeError):
        codec_for("foxglove.PointCloud", "protobuf", b"not a descriptor set", "protobuf")
