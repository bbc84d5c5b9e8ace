"""The point-cloud codec against messages serialised by rosbags, genpy, protobuf and json."""

from __future__ import annotations

import base64
import json
import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.pointcloud.codec import (
    CloudDecodeError,
    FoxgloveJsonCodec,
    FoxgloveProtobufCodec,
    PointCloud2Codec,
    PointField,
    _grid,
    codec_for,
    extra_layout,
    find_intensity,
    is_pointcloud_schema,
    labelled_bytes,
    labelled_layout,
    output_field_names,
    xyz_intensity,
)
from tests.helpers.logs import (
    LAYOUTS,
    Layout,
    SampleCloud,
    _rosbags_cloud,
    foxglove_classes,
    make_cloud,
)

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
    codec = _protobuf_codec(PointCloud)
    assert isinstance(codec, FoxgloveProtobufCodec)
    cloud = codec.decode(msg.SerializeToString())
    assert cloud.stamp_ns == 12_000_000_345 and cloud.num_points == 50
    assert cloud.frame_id == "lidar" and cloud.is_bigendian is False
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


def _protobuf_codec(PointCloud) -> FoxgloveProtobufCodec:
    """The protobuf codec built, as a reader does, from a FileDescriptorSet of the PointCloud schema."""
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
    return codec_for("foxglove.PointCloud", "protobuf", fds.SerializeToString(), "protobuf")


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


# ------------------------------------------------------------------------- exact layouts, values and errors
XYZ12 = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1)], 12)


def _points(layout: Layout, values: dict[str, np.ndarray], width: int) -> bytes:
    """One row of ``width`` points of ``layout`` (little-endian unless the layout says otherwise)."""
    order = ">" if layout.bigendian else "<"
    dt = np.dtype(
        {
            "names": [f[0] for f in layout.fields],
            "formats": [order + f[1] if f[3] == 1 else (order + f[1], (f[3],)) for f in layout.fields],
            "offsets": [f[2] for f in layout.fields],
            "itemsize": layout.point_step,
        }
    )
    arr = np.zeros(width, dtype=dt)
    for name, v in values.items():
        arr[name] = v
    return arr.tobytes()


def _pc2_msg(layout: Layout, data: bytes, width: int, ros1: bool = False, **changes):
    """A rosbags PointCloud2 of ``layout`` over ``data``; ``changes`` overrides message attributes."""
    c = SampleCloud(layout, data, width, np.zeros((0, 3)), None, 1_700_000_000_123_456_789)
    msg = _rosbags_cloud(TS1 if ros1 else TS2, c, 3, ros1)
    for key, value in changes.items():
        setattr(msg, key, value)
    return msg


def _cdr(msg, little: bool = True) -> bytes:
    return bytes(TS2.serialize_cdr(msg, PC2, little_endian=little))


def _json_cloud(fields, data: bytes, stride: int, **more) -> bytes:
    return json.dumps(
        {"point_stride": stride, "fields": fields, "data": base64.b64encode(data).decode(), **more}
    ).encode()


XYZ_JSON = [{"name": n, "offset": o, "type": 7} for n, o in (("x", 0), ("y", 4), ("z", 8))]


def test_column_is_native_first_element_and_a_view_where_it_can_be():
    c = make_cloud("organised", 40, seed=3)
    cloud = PointCloud2Codec(cdr=True).decode(_ros_message(c, "cdr-le"))
    rows = np.frombuffer(c.data, np.uint8).reshape(c.height, c.row_step)[:, : c.width * 28]
    normal0 = rows.reshape(c.n, 28)[:, 12:16].copy().view("<u4").ravel()
    assert cloud.column("normal").shape == (40,)
    np.testing.assert_array_equal(cloud.column("normal").view("<u4"), normal0)  # normal[0], bit for bit
    assert cloud.grid["x"].shape == (4, 10) and cloud.grid["normal"].shape == (4, 10, 3)
    # big-endian fields come back in native order with their own type (uint8 stays uint8)
    be = make_cloud("reordered_be", 20, seed=2)
    bcloud = PointCloud2Codec(cdr=False).decode(_ros_message(be, "ros1"))
    assert bcloud.column("intensity").dtype == np.dtype(np.uint8)
    assert bcloud.column("x").dtype == np.dtype("=f8") and bcloud.column("x").dtype.isnative
    np.testing.assert_array_equal(bcloud.column("x"), be.xyz[:, 0])
    # a little-endian column of a one-row cloud is a view over the message, not a copy
    plain = make_cloud("plain", 20, seed=2)
    raw = _ros_message(plain, "cdr-le")
    pcloud = PointCloud2Codec(cdr=True).decode(raw)
    assert pcloud.column("x").dtype == np.float32
    assert np.shares_memory(pcloud.column("x"), np.frombuffer(raw, np.uint8))


def test_point_dtype_covers_the_whole_point_and_count_fields_are_sub_arrays():
    lay = Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("uv", "f4", 12, 2)], 24)
    data = _points(lay, {"x": [1, 2, 3], "uv": [[5, 6], [7, 8], [9, 10]]}, 3)
    data = bytes(b if i % 24 < 20 else 0xA0 + i % 24 for i, b in enumerate(data))  # padding garbage
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(lay, data, 3)))
    assert cloud.grid["x"].shape == (1, 3) and cloud.grid["uv"].shape == (1, 3, 2)
    np.testing.assert_array_equal(cloud.grid["uv"][0], [[5, 6], [7, 8], [9, 10]])
    np.testing.assert_array_equal(cloud.column("uv"), [5, 7, 9])
    assert cloud.points.dtype.itemsize == 24 and cloud.points.tobytes() == data  # padding included
    assert [(f.name, f.offset, f.dtype.str, f.count) for f in cloud.fields] == [
        ("x", 0, "<f4", 1),
        ("y", 4, "<f4", 1),
        ("z", 8, "<f4", 1),
        ("uv", 12, "<f4", 2),
    ]


def test_raw_holds_the_unsigned_point_bytes():
    data = bytes(range(200, 236))  # bytes >= 128 read back as themselves, not as negative numbers
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(XYZ12, data, 3)))
    assert cloud.raw.tobytes() == data and list(cloud.raw[:3]) == [200, 201, 202]
    fox = FoxgloveJsonCodec().decode(_json_cloud(XYZ_JSON, data, 12))
    assert fox.raw.tobytes() == data and list(fox.raw[:3]) == [200, 201, 202]


def test_xyz_intensity_scales_and_zeroes_non_finite_intensity():
    lay = LAYOUTS["plain"]
    inten = np.array([1.0, np.nan, np.inf, -np.inf, 2.5], np.float32)
    data = _points(lay, {"x": np.arange(5), "y": 1, "z": 2, "intensity": inten}, 5)
    cloud = FoxgloveJsonCodec().decode(
        _json_cloud([*XYZ_JSON, {"name": "intensity", "offset": 12, "type": 7}], data, 16)
    )
    np.testing.assert_array_equal(xyz_intensity(cloud, "intensity", 2.0)[:, 3], [2.0, 0, 0, 0, 5.0])
    np.testing.assert_array_equal(xyz_intensity(cloud, "intensity", 0.5)[:, 3], [0.5, 0, 0, 0, 1.25])
    pts = xyz_intensity(cloud, "intensity", 1.0)
    assert pts.dtype == np.float32
    np.testing.assert_array_equal(
        pts, [[0, 1, 2, 1.0], [1, 1, 2, 0], [2, 1, 2, 0], [3, 1, 2, 0], [4, 1, 2, 2.5]]
    )
    assert find_intensity(("i", "intensity")) == "intensity" and find_intensity(("remission",)) == "remission"
    assert find_intensity(("x", "y")) is None


def test_field_names_empty_and_duplicate_are_renamed():
    fields = XYZ_JSON + [{"name": "", "offset": 12, "type": 7}] + [{"name": "t", "offset": 12, "type": 7}] * 3
    cloud = FoxgloveJsonCodec().decode(_json_cloud(fields, bytes(32), 16))
    assert cloud.field_names == ("x", "y", "z", "_", "t", "t_1", "t_2")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"datatype": 200}, "field 'y' has unknown datatype 200"),
        ({"count": 2}, "field 'y' has count > 1"),
        ({"name": "u"}, r"cloud has no 'y' field \(fields: x, u, z\)"),
        ({"offset": 9}, r"field 'y' \(offset 9, 1 x 4 bytes\) does not fit in a point of 12 bytes"),
    ],
)
def test_bad_field_lists_say_what_is_wrong(change, message):
    msg = _pc2_msg(XYZ12, bytes(24), 2)
    for key, value in change.items():
        setattr(msg.fields[1], key, value)
    with pytest.raises(CloudDecodeError, match=f"^{message}$"):
        PointCloud2Codec(cdr=True).decode(_cdr(msg))


def test_count_field_must_fit_its_whole_length():
    ok = Layout([*XYZ12.fields, ("n", "f4", 12, 2)], 20)  # 12 + 2 x 4 = 20: fits exactly
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(ok, bytes(40), 2)))
    assert cloud.fields[-1].count == 2
    bad = Layout([*XYZ12.fields, ("n", "f4", 12, 3)], 20)
    with pytest.raises(
        CloudDecodeError, match=r"field 'n' \(offset 12, 3 x 4 bytes\) does not fit in a point of 20"
    ):
        PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(bad, bytes(40), 2)))


@pytest.mark.parametrize(
    ("changes", "length", "message"),
    [
        ({"row_step": 35}, 36, r"^row_step 35 < width 3 x point_step 12$"),
        ({"height": 2, "row_step": 40}, 75, r"^data holds 75 bytes, 2x3 points need 76$"),
        ({"width": 1, "row_step": 12}, 11, r"^data holds 11 bytes, 1x1 points need 12$"),
    ],
)
def test_data_too_short_for_its_grid(changes, length, message):
    msg = _pc2_msg(XYZ12, bytes(length), 3)
    for key, value in changes.items():
        setattr(msg, key, value)
    with pytest.raises(CloudDecodeError, match=message):
        PointCloud2Codec(cdr=True).decode(_cdr(msg))


def test_grid_needs_no_padding_after_the_last_row():
    row0 = _points(XYZ12, {"x": [1, 2, 3], "y": 4, "z": 5}, 3) + b"\xee" * 4
    row1 = _points(XYZ12, {"x": [6, 7, 8], "y": 9, "z": 10}, 3)  # 40 + 36 = 76 bytes, exactly enough
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(XYZ12, row0 + row1, 3, height=2, row_step=40)))
    assert cloud.grid.shape == (2, 3) and cloud.organised
    np.testing.assert_array_equal(cloud.column("x"), [1, 2, 3, 6, 7, 8])
    np.testing.assert_array_equal(cloud.column("z"), [5, 5, 5, 10, 10, 10])


def test_single_point_and_pointless_grids():
    one = PointCloud2Codec(cdr=True).decode(
        _cdr(_pc2_msg(XYZ12, _points(XYZ12, {"x": 7, "y": 8, "z": 9}, 1), 1))
    )
    np.testing.assert_array_equal(xyz_intensity(one, None, 1.0), [[7, 8, 9, 0]])
    no_rows = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(XYZ12, b"", 5, height=0)))
    assert no_rows.grid.shape == (0, 5) and no_rows.num_points == 0
    empty_rows = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(XYZ12, b"", 0, height=2, row_step=16)))
    assert empty_rows.grid.shape == (2, 0) and empty_rows.num_points == 0


def test_one_byte_points():
    """x, y and z may alias one uint8: a point_step of 1 is a valid (if odd) cloud."""
    lay = Layout([("x", "u1", 0, 1), ("y", "u1", 0, 1), ("z", "u1", 0, 1)], 1)
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(_pc2_msg(lay, b"\x05\x06\x07", 3)))
    np.testing.assert_array_equal(cloud.column("y"), [5, 6, 7])
    fields = [{"name": n, "offset": 0, "type": "UINT8"} for n in "xyz"]
    fox = FoxgloveJsonCodec().decode(_json_cloud(fields, b"\x05\x06\x07", 1))
    assert fox.num_points == 3
    np.testing.assert_array_equal(fox.column("z"), [5, 6, 7])


def test_grid_rejects_a_non_positive_point_step_with_points():
    fields = tuple(PointField(n, 0, np.dtype("u1")) for n in "xyz")
    with pytest.raises(CloudDecodeError, match=r"^point_step 0 is not positive$"):
        _grid(memoryview(b""), fields, 1, 1, 0, 0)
    assert _grid(memoryview(b""), fields, 0, 3, 0, 0).shape == (0, 3)


@pytest.mark.parametrize(
    ("step", "layout"), [(12, (12, 16, 20)), (13, (13, 16, 20)), (15, (15, 16, 20)), (16, (16, 20, 24))]
)
def test_labelled_layout_aligns_score_to_four_bytes(step, layout):
    assert labelled_layout(type("C", (), {"point_step": step})()) == layout


def test_output_names_move_aside_for_an_existing_score():
    fields = [*XYZ_JSON, {"name": "score", "offset": 12, "type": 7}]
    cloud = FoxgloveJsonCodec().decode(_json_cloud(fields, bytes(32), 16))
    assert output_field_names(cloud) == ("label_pred", "score_pred")


def _plain_cloud(n: int = 6):
    lay = LAYOUTS["plain"]
    data = _points(lay, {"x": np.arange(n), "y": 1, "z": 2, "intensity": 0.5}, n)
    return FoxgloveJsonCodec().decode(
        _json_cloud([*XYZ_JSON, {"name": "intensity", "offset": 12, "type": 7}], data, 16)
    )


def test_extra_layout_aligns_each_field_and_renames_clashes():
    cloud = _plain_cloud()
    u1, u2, f4 = np.zeros(6, np.uint8), np.zeros(6, ">u2"), np.zeros(6, np.float32)
    fields, step = extra_layout(
        cloud, [("r", u1), ("g", u1), ("b", u1), ("ring", u2), ("entropy", f4), ("x", f4), ("label", u1)]
    )
    assert fields == [
        ("r", 24, np.dtype("u1")),
        ("g", 25, np.dtype("u1")),
        ("b", 26, np.dtype("u1")),
        ("ring", 28, np.dtype("u2")),  # byte order dropped: the cloud's own order is used when written
        ("entropy", 32, np.dtype("f4")),
        ("x_pred", 36, np.dtype("f4")),
        ("label_pred", 40, np.dtype("u1")),
    ]
    assert all(type(off) is int for _, off, _ in fields)
    assert step == 44
    assert extra_layout(cloud, [("r", u1), ("g", u1), ("b", u1)])[1] == 28
    assert extra_layout(cloud, [("e", f4), ("f", f4)]) == (
        [("e", 24, np.dtype("f4")), ("f", 28, np.dtype("f4"))],
        32,
    )


def test_labelled_bytes_checks_counts_and_takes_any_shape():
    cloud = _plain_cloud()
    with pytest.raises(ValueError, match=r"^5 labels / 6 scores for 6 points$"):
        labelled_bytes(cloud, np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match=r"^6 labels / 7 scores for 6 points$"):
        labelled_bytes(cloud, np.zeros(6), np.zeros(7))
    c = make_cloud("organised", 40, seed=3)
    org = PointCloud2Codec(cdr=True).decode(_ros_message(c, "cdr-le"))
    labels = (np.arange(40) % 9).astype(np.uint8)
    gray = np.arange(40, dtype=np.uint8) + 100
    data, step = labelled_bytes(
        org, labels.reshape(4, 10), np.full((4, 10), 0.25), [("gray", gray.reshape(4, 10))]
    )
    assert step == 40 and data.shape == (40 * 40,)
    rows = data.reshape(40, 40)
    np.testing.assert_array_equal(rows[:, 28], labels)
    np.testing.assert_array_equal(rows[:, 32:36].copy().view("<f4").ravel(), 0.25)
    np.testing.assert_array_equal(rows[:, 36], gray)
    assert not rows[:, 29:32].any() and not rows[:, 37:].any()  # alignment padding is zero


def _extras(n: int) -> list[tuple[str, np.ndarray]]:
    return [
        ("r", np.arange(n, dtype=np.uint8) + 10),
        ("ring", np.arange(n, dtype=np.uint16) + 300),
        ("entropy", np.linspace(0, 1, n, dtype=np.float32)),
        ("x", np.full(n, -1.5, np.float32)),
    ]


def test_pointcloud2_encode_with_extra_fields_exact_layout():
    c = make_cloud("plain", 6, seed=4)
    for kind in ("ros1", "cdr-le"):
        codec = PointCloud2Codec(cdr=kind != "ros1")
        cloud = codec.decode(_ros_message(c, kind))
        labels, scores, extra = np.arange(6, dtype=np.uint8), np.full(6, 0.75, np.float32), _extras(6)
        out = codec.encode(cloud, labels, scores, extra)
        msg = TS1.deserialize_ros1(out, PC2) if kind == "ros1" else TS2.deserialize_cdr(out, PC2)
        assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields][4:] == [
            ("label", 16, 2, 1),
            ("score", 20, 7, 1),
            ("r", 24, 2, 1),
            ("ring", 26, 4, 1),
            ("entropy", 28, 7, 1),
            ("x_pred", 32, 7, 1),
        ]
        assert (msg.point_step, msg.row_step, msg.width, msg.height) == (36, 216, 6, 1)
        rows = np.asarray(msg.data, np.uint8).reshape(6, 36)
        np.testing.assert_array_equal(rows[:, :16], np.frombuffer(c.data, np.uint8).reshape(6, 16))
        np.testing.assert_array_equal(rows[:, 24], extra[0][1])
        np.testing.assert_array_equal(rows[:, 26:28].copy().view("<u2").ravel(), extra[1][1])
        np.testing.assert_array_equal(rows[:, 28:32].copy().view("<f4").ravel(), extra[2][1])
        np.testing.assert_array_equal(rows[:, 32:36].copy().view("<f4").ravel(), -1.5)
        back = codec.decode(out)
        np.testing.assert_array_equal(back.column("ring"), extra[1][1])


def test_big_endian_cloud_gets_big_endian_extra_fields():
    be = make_cloud("reordered_be", 5, seed=2)
    codec = PointCloud2Codec(cdr=True)
    cloud = codec.decode(_ros_message(be, "cdr-be"))
    scores, ent = np.linspace(0, 1, 5, dtype=np.float32), np.arange(5, dtype=np.float32) + 0.5
    out = codec.encode(
        cloud, np.ones(5, np.uint8), scores, [("r", np.full(5, 9, np.uint8)), ("entropy", ent)]
    )
    msg = TS2.deserialize_cdr(out, PC2)
    assert msg.is_bigendian and (msg.point_step, msg.row_step) == (56, 280)
    assert [(f.name, f.offset, f.datatype) for f in msg.fields][-2:] == [("r", 48, 2), ("entropy", 52, 7)]
    rows = np.asarray(msg.data, np.uint8).reshape(5, 56)
    np.testing.assert_array_equal(rows[:, 44:48].copy().view(">f4").ravel(), scores)
    np.testing.assert_array_equal(rows[:, 52:56].copy().view(">f4").ravel(), ent)
    np.testing.assert_array_equal(codec.decode(out).column("entropy"), ent)


def test_foxglove_encodes_extra_fields_json_and_protobuf():
    cloud = _plain_cloud()
    extra = _extras(6)
    out = json.loads(FoxgloveJsonCodec().encode(cloud, np.zeros(6, np.uint8), np.ones(6, np.float32), extra))
    assert out["point_stride"] == 36
    assert out["fields"] == [
        *XYZ_JSON,
        {"name": "intensity", "offset": 12, "type": 7},
        {"name": "label", "offset": 16, "type": 1},
        {"name": "score", "offset": 20, "type": 7},
        {"name": "r", "offset": 24, "type": 1},
        {"name": "ring", "offset": 26, "type": 3},
        {"name": "entropy", "offset": 28, "type": 7},
        {"name": "x_pred", "offset": 32, "type": 7},
    ]
    rows = np.frombuffer(base64.b64decode(out["data"]), np.uint8).reshape(6, 36)
    np.testing.assert_array_equal(rows[:, 26:28].copy().view("<u2").ravel(), extra[1][1])
    PointCloud, PackedElementField = foxglove_classes()
    msg = PointCloud(frame_id="lidar", point_stride=16, data=cloud.raw.tobytes())
    for f in cloud.fields:
        msg.fields.append(PackedElementField(name=f.name, offset=f.offset, type=7))
    codec = _protobuf_codec(PointCloud)
    pcloud = codec.decode(msg.SerializeToString())
    pout = PointCloud.FromString(codec.encode(pcloud, np.zeros(6, np.uint8), np.ones(6, np.float32), extra))
    assert pout.point_stride == 36
    assert [(f.name, f.offset, f.type) for f in pout.fields][4:] == [
        (d["name"], d["offset"], d["type"]) for d in out["fields"][4:]
    ]
    assert pout.data == base64.b64decode(out["data"])


def test_json_encode_is_compact_and_keeps_every_field():
    cloud = _plain_cloud(2)
    raw = FoxgloveJsonCodec().encode(cloud, np.zeros(2, np.uint8), np.ones(2, np.float32))
    assert b" " not in raw
    assert [f["name"] for f in json.loads(raw)["fields"]] == ["x", "y", "z", "intensity", "label", "score"]


def test_json_defaults_for_missing_keys():
    base = {"point_stride": 12, "fields": XYZ_JSON}
    cloud = FoxgloveJsonCodec().decode(json.dumps(base).encode())  # no data, stamp or frame
    assert (cloud.num_points, cloud.stamp_ns, cloud.frame_id) == (0, 0, "")
    assert (
        FoxgloveJsonCodec().decode(json.dumps({**base, "timestamp": {"sec": 3}}).encode()).stamp_ns
        == 3 * 10**9
    )
    assert FoxgloveJsonCodec().decode(json.dumps({**base, "timestamp": {"nsec": 9}}).encode()).stamp_ns == 9
    named = FoxgloveJsonCodec().decode(json.dumps({**base, "frame_id": "velo"}).encode())
    assert named.frame_id == "velo"
    # a field without a name is "_", without an offset sits at 0
    fields = [*XYZ_JSON, {"type": 2}, {"name": "q", "type": 1}]
    cloud = FoxgloveJsonCodec().decode(_json_cloud(fields, bytes(range(1, 25)), 12))
    assert [(f.name, f.offset) for f in cloud.fields][3:] == [("_", 0), ("q", 0)]
    np.testing.assert_array_equal(cloud.column("q"), [1, 13])
    # base64 with line breaks (MIME style) is accepted
    data = _points(XYZ12, {"x": [1, 2]}, 2)
    b64 = base64.encodebytes(data).decode()
    assert "\n" in b64
    lined = FoxgloveJsonCodec().decode(json.dumps({**base, "data": b64}).encode())
    np.testing.assert_array_equal(lined.column("x"), [1, 2])


@pytest.mark.parametrize(
    ("msg", "message"),
    [
        ({"point_stride": 12}, r"^cloud has no 'x' field \(fields: none\)$"),
        ({"fields": XYZ_JSON}, r"^field 'x' \(offset 0, 1 x 4 bytes\) does not fit in a point of 0 bytes$"),
        ({"point_stride": 12, "fields": [{"name": "x", "offset": 0}]}, "^field 'x' has unknown datatype 0$"),
        (
            {"point_stride": 12, "fields": [{"name": "x", "type": "FLOAT16"}]},
            "^field 'x' has unknown datatype 0$",
        ),
        (
            {"point_stride": 12, "fields": XYZ_JSON, "data": base64.b64encode(bytes(13)).decode()},
            "^data length 13 is not a multiple of point_stride 12$",
        ),
    ],
)
def test_bad_json_clouds_say_what_is_wrong(msg, message):
    with pytest.raises(CloudDecodeError, match=message):
        FoxgloveJsonCodec().decode(json.dumps(msg).encode())


def test_unparsable_messages_raise_decode_error_with_the_cause():
    with pytest.raises(CloudDecodeError, match=r"^cannot parse JSON foxglove.PointCloud: "):
        FoxgloveJsonCodec().decode(b"{not json")
    PointCloud, _ = foxglove_classes()
    with pytest.raises(CloudDecodeError, match=r"^cannot parse protobuf message: "):
        _protobuf_codec(PointCloud).decode(b"\xff\xff\xff")
    with pytest.raises(
        CloudDecodeError, match=r"^cannot build protobuf type foxglove.PointCloud from its schema: "
    ):
        FoxgloveProtobufCodec("foxglove.PointCloud", b"not a descriptor set")


def _cdr_head(nfields: int) -> bytes:
    """A CDR little-endian PointCloud2 cut right after its field count (36 bytes)."""
    return (
        b"\x00\x01\x00\x00"
        + struct.pack("<iII", 1, 2, 6)
        + b"lidar\x00\x00\x00"
        + struct.pack("<III", 1, 1, nfields)
    )


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        (b"\x00\x01\x00", "^message shorter than its CDR header$"),
        (b"\x00\x01\x00\x00", "^message ends after 4 bytes, inside its header$"),
        (b"\x00\x02\x00\x00" + bytes(40), "^unsupported CDR representation 0x0002$"),
        (b"\x01\x00\x00\x00" + bytes(40), "^unsupported CDR representation 0x0100$"),
        (b"\x01\x01\x00\x00" + bytes(40), "^unsupported CDR representation 0x0101$"),
        (b"\x80\x01\x00\x00" + bytes(40), "^unsupported CDR representation 0x8001$"),
        (_cdr_head(4097), "^implausible field count 4097$"),
        (_cdr_head(0xFFFFFFFF), "^implausible field count 4294967295$"),
        (_cdr_head(4096), "^message ends after 36 bytes, inside its header$"),
    ],
)
def test_bad_cdr_headers_say_what_is_wrong(raw, message):
    with pytest.raises(CloudDecodeError, match=message):
        PointCloud2Codec(cdr=True).decode(raw)


def test_truncated_messages_say_where_they_end():
    raw = _cdr(_pc2_msg(XYZ12, bytes(120), 10))
    assert raw[12:22] == b"\x06\x00\x00\x00lidar\x00"  # frame_id ends at byte 22
    codec = PointCloud2Codec(cdr=True)
    cases = [
        (22, "^message ends after 22 bytes, inside its header$"),  # the string fits exactly
        (21, "^string runs past the end of the message$"),
        (30, "^message ends after 30 bytes, inside its header$"),
        (len(raw) - 11, "^data array claims 120 bytes, message has 110 left$"),
    ]
    for end, message in cases:
        with pytest.raises(CloudDecodeError, match=message):
            codec.decode(raw[:end])


def test_is_dense_travels_and_defaults_to_dense_when_missing():
    codec = PointCloud2Codec(cdr=True)
    for dense in (False, True):
        raw = _cdr(_pc2_msg(XYZ12, bytes(24), 2, is_dense=dense))
        out = codec.encode(codec.decode(raw), np.zeros(2, np.uint8), np.zeros(2, np.float32))
        assert out[-1] == int(dense) and TS2.deserialize_cdr(out, PC2).is_dense is dense
    raw = _cdr(_pc2_msg(XYZ12, bytes(24), 2, is_dense=False))[:-1]  # the message ends with its data
    out = codec.encode(codec.decode(raw), np.zeros(2, np.uint8), np.zeros(2, np.float32))
    assert out[-1] == 1 and TS2.deserialize_cdr(out, PC2).is_dense is True


def test_header_strings_and_stamps_read_exactly():
    msg = _pc2_msg(XYZ12, bytes(24), 2)
    msg.header.frame_id = "lidarX"
    msg.header.stamp.sec, msg.header.stamp.nanosec = -2, 5  # before 1970
    cloud = PointCloud2Codec(cdr=True).decode(_cdr(msg))
    assert cloud.frame_id == "lidarX" and cloud.stamp_ns == -2 * 10**9 + 5
    ros1 = _pc2_msg(XYZ12, bytes(24), 2, ros1=True)
    ros1.header.frame_id = "velo\x00"
    assert PointCloud2Codec(cdr=False).decode(bytes(TS1.serialize_ros1(ros1, PC2))).frame_id == "velo\x00"
    raw = bytearray(_cdr(_pc2_msg(XYZ12, bytes(24), 2)))
    raw[18] = 0xFF  # "li\xffar": not UTF-8
    assert PointCloud2Codec(cdr=True).decode(bytes(raw)).frame_id == "li\ufffdar"


def test_codec_kinds_and_schema_names():
    assert PointCloud2Codec(cdr=True).kind == "ros2" and PointCloud2Codec(cdr=False).kind == "ros1"
    raw = _cdr(_pc2_msg(XYZ12, _points(XYZ12, {"x": [3, 4]}, 2), 2))
    cdr = codec_for("sensor_msgs/msg/PointCloud2", "ros2msg", b"", "cdr")
    assert cdr.kind == "ros2"
    np.testing.assert_array_equal(cdr.decode(raw).column("x"), [3, 4])
    ros1 = _pc2_msg(XYZ12, _points(XYZ12, {"x": [3, 4]}, 2), 2, ros1=True)
    r1 = codec_for("sensor_msgs/PointCloud2", "ros1msg", b"", "ros1")
    np.testing.assert_array_equal(r1.decode(bytes(TS1.serialize_ros1(ros1, PC2))).column("x"), [3, 4])
    assert all(
        map(
            is_pointcloud_schema,
            ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2", "foxglove.PointCloud"),
        )
    )
    assert not is_pointcloud_schema("sensor_msgs/msg/Image")
