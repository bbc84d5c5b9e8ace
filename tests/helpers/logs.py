"""Test inputs for the labeller: clouds with awkward layouts written by the real writers.

Every log is written with the library a user would use (mcap, mcap_ros1, mcap_ros2, mcap_protobuf,
rosbags), never by our own encoder, so reading it back tests our decoder against theirs.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from harpnext.presets import Preset

ROS_CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
FOXGLOVE_CODES = {"u1": 1, "i1": 2, "u2": 3, "i2": 4, "u4": 5, "i4": 6, "f4": 7, "f8": 8}


@dataclass
class Layout:
    """A point layout: (name, numpy type code, offset, count) per field, in wire order."""

    fields: list[tuple[str, str, int, int]]
    point_step: int
    bigendian: bool = False
    height: int = 1
    row_pad: int = 0  # extra bytes at the end of each row (row_step padding)


LAYOUTS: dict[str, Layout] = {
    # the common Velodyne-like layout
    "plain": Layout(
        [("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1), ("intensity", "f4", 12, 1)], 16
    ),
    # padding inside the point, ring and time fields, point_step larger than the fields
    "padded": Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("z", "f4", 8, 1),
            ("intensity", "f4", 16, 1),
            ("ring", "u2", 20, 1),
            ("time", "f4", 24, 1),
        ],
        32,
    ),
    # other field order, float64 coordinates, uint8 intensity, big-endian
    "reordered_be": Layout(
        [
            ("intensity", "u1", 0, 1),
            ("ring", "u2", 2, 1),
            ("z", "f8", 8, 1),
            ("y", "f8", 16, 1),
            ("x", "f8", 24, 1),
        ],
        40,
        bigendian=True,
    ),
    # organised (height 4) with row_step padding and a count=3 field
    "organised": Layout(
        [
            ("x", "f4", 0, 1),
            ("y", "f4", 4, 1),
            ("z", "f4", 8, 1),
            ("normal", "f4", 12, 3),
            ("reflectivity", "u2", 24, 1),
        ],
        28,
        height=4,
        row_pad=12,
    ),
    # no intensity at all
    "noint": Layout([("x", "f4", 0, 1), ("y", "f4", 4, 1), ("z", "f4", 8, 1)], 12),
}


@dataclass
class SampleCloud:
    """One cloud: wire bytes plus the values written into them."""

    layout: Layout
    data: bytes
    width: int
    xyz: np.ndarray  # (N,3) float64, NaN rows where the point is a NaN return
    intensity: np.ndarray | None
    stamp_ns: int
    frame_id: str = "lidar"
    extra: dict = field(default_factory=dict)

    @property
    def height(self) -> int:
        return self.layout.height

    @property
    def row_step(self) -> int:
        return self.width * self.layout.point_step + self.layout.row_pad

    @property
    def n(self) -> int:
        return self.height * self.width


def make_cloud(
    layout: str | Layout,
    n: int,
    seed: int = 0,
    stamp_ns: int = 1_700_000_000_123_456_789,
    nan_every: int = 7,
    frame_id: str = "lidar",
) -> SampleCloud:
    """A cloud of ``n`` points (rounded to the layout's height) around a sensor at the origin.

    Every ``nan_every``-th point is a NaN return; one point is +inf. Padding bytes hold random
    garbage, so a test can check that they travel unchanged.
    """
    lay = LAYOUTS[layout] if isinstance(layout, str) else layout
    rng = np.random.default_rng(seed)
    width = max(n // lay.height, 1)
    total = width * lay.height
    row_step = width * lay.point_step + lay.row_pad
    buf = rng.integers(0, 256, size=lay.height * row_step, dtype=np.uint8)
    order = ">" if lay.bigendian else "<"
    dt = np.dtype(
        {
            "names": [f[0] for f in lay.fields],
            "formats": [(order + f[1]) if f[3] == 1 else (order + f[1], (f[3],)) for f in lay.fields],
            "offsets": [f[2] for f in lay.fields],
            "itemsize": lay.point_step,
        }
    )
    grid = np.ndarray((lay.height, width), dtype=dt, buffer=buf, strides=(row_step, lay.point_step))
    r = rng.uniform(2.0, 40.0, total)
    az = rng.uniform(-np.pi, np.pi, total)
    el = np.deg2rad(rng.uniform(-25.0, 8.0, total))
    xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1)
    if nan_every:
        xyz[::nan_every] = np.nan
    if total > 3:
        xyz[3] = [np.inf, 0.0, 0.0]
    names = [f[0] for f in lay.fields]
    for i, c in enumerate("xyz"):
        grid[c] = xyz[:, i].reshape(lay.height, width)
    xyz = grid_values(grid, ("x", "y", "z"))  # what the wire holds (float32 rounding)
    intensity = None
    for name in ("intensity", "reflectivity"):
        if name in names:
            kind = {f[0]: f[1] for f in lay.fields}[name]
            vals = rng.integers(0, 256, total) if kind[0] in "ui" else rng.uniform(0.0, 1.0, total)
            grid[name] = vals.reshape(lay.height, width)
            intensity = grid[name].reshape(-1).astype(np.float64)
    if "ring" in names:
        grid["ring"] = (np.arange(total) % 32).reshape(lay.height, width)
    if "time" in names:
        grid["time"] = np.linspace(0, 0.1, total, dtype=np.float32).reshape(lay.height, width)
    return SampleCloud(lay, buf.tobytes(), width, xyz, intensity, stamp_ns, frame_id)


def grid_values(grid: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    return np.stack([grid[n].reshape(-1).astype(np.float64) for n in names], 1)


def ros_fields(cloud: SampleCloud) -> list[dict]:
    return [
        {"name": n, "offset": o, "datatype": ROS_CODES[t], "count": c} for n, t, o, c in cloud.layout.fields
    ]


# ------------------------------------------------------------------------------------------ MCAP writers
def ros2_msgdef() -> str:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("sensor_msgs/msg/PointCloud2", ros_version=2)[0]


def _ros2_dict(c: SampleCloud) -> dict:
    return {
        "header": {
            "stamp": {"sec": c.stamp_ns // 10**9, "nanosec": c.stamp_ns % 10**9},
            "frame_id": c.frame_id,
        },
        "height": c.height,
        "width": c.width,
        "fields": ros_fields(c),
        "is_bigendian": c.layout.bigendian,
        "point_step": c.layout.point_step,
        "row_step": c.row_step,
        "data": c.data,
        "is_dense": False,
    }


STRING_MSGDEF = "string data\n"


def write_ros2_mcap(
    path: Path,
    clouds: dict[str, list[SampleCloud]],
    *,
    chatter: int = 3,
    start_ns: int = 1_000_000_000,
    period_ns: int = 100_000_000,
    metadata: bool = True,
    attachment: bool = True,
    chunk_size: int = 1024 * 1024,
    compression=None,
) -> dict:
    """A ROS 2 MCAP: PointCloud2 topics interleaved with a /chatter String topic, metadata, attachment.

    Returns {"lidar": [(topic, log_time)], "chatter": [(log_time, data bytes)]}.
    """
    from mcap_ros2.writer import Writer

    kw = {} if compression is None else {"compression": compression}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, **kw)
        pc_schema = w.register_msgdef("sensor_msgs/msg/PointCloud2", ros2_msgdef())
        str_schema = w.register_msgdef("std_msgs/msg/String", STRING_MSGDEF)
        if metadata:
            w.add_metadata("recording", {"vehicle": "test-car", "driver": "pytest"})
        if attachment:
            w.add_attachment(
                create_time=5,
                log_time=start_ns,
                name="calib.yaml",
                media_type="text/yaml",
                data=b"lidar: {x: 1.0}\n",
            )
        out = _interleave(clouds, chatter, start_ns, period_ns)
        for kind, topic, t, item, seq in out:
            if kind == "cloud":
                w.write_message(
                    topic, pc_schema, _ros2_dict(item), log_time=t, publish_time=t + 7, sequence=seq
                )
            else:
                w.write_message(
                    "/chatter",
                    str_schema,
                    {"data": item},
                    log_time=t,
                    publish_time=t + 3,
                    sequence=seq,
                )
        w.finish()
    return _summary(out)


def _interleave(clouds, chatter, start_ns, period_ns):
    items = []
    t = start_ns
    seq = 0
    count = max([len(v) for v in clouds.values()] + [0])
    for i in range(max(count, chatter)):
        for topic, cs in clouds.items():
            if i < len(cs):
                items.append(("cloud", topic, t, cs[i], seq))
                t += period_ns // 4
                seq += 1
        if i < chatter:
            items.append(("chatter", "/chatter", t, f"hello {i}", seq))
            t += period_ns // 4
            seq += 1
    return items


def _summary(items):
    return {
        "lidar": [(topic, t) for kind, topic, t, _, _ in items if kind == "cloud"],
        "chatter": [t for kind, _, t, _, _ in items if kind == "chatter"],
    }


def write_ros1_mcap(path: Path, clouds: dict[str, list[SampleCloud]], chatter: int = 2) -> dict:
    """A ROS 1 MCAP written by mcap_ros1 with genpy message classes built from the msgdef."""
    from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
    from mcap_ros1._vendor.genpy.rostime import Time
    from mcap_ros1.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    classes = generate_dynamic(
        "sensor_msgs/PointCloud2",
        ts.generate_msgdef("sensor_msgs/msg/PointCloud2", ros_version=1)[0],
    )
    strings = generate_dynamic("std_msgs/String", "string data\n")
    PC2, PF, Header = (
        classes["sensor_msgs/PointCloud2"],
        classes["sensor_msgs/PointField"],
        classes["std_msgs/Header"],
    )
    items = _interleave(clouds, chatter, 2_000_000_000, 100_000_000)
    with open(path, "wb") as f:
        w = Writer(f)
        for kind, topic, t, item, seq in items:
            if kind == "cloud":
                c = item
                msg = PC2(
                    header=Header(
                        seq=seq,
                        stamp=Time(c.stamp_ns // 10**9, c.stamp_ns % 10**9),
                        frame_id=c.frame_id,
                    ),
                    height=c.height,
                    width=c.width,
                    fields=[PF(**d) for d in ros_fields(c)],
                    is_bigendian=c.layout.bigendian,
                    point_step=c.layout.point_step,
                    row_step=c.row_step,
                    data=c.data,
                    is_dense=False,
                )
                w.write_message(topic, msg, log_time=t, publish_time=t, sequence=seq)
            else:
                w.write_message(
                    "/chatter",
                    strings["std_msgs/String"](data=item),
                    log_time=t,
                    publish_time=t,
                    sequence=seq,
                )
        w.finish()
    return _summary(items)


def foxglove_classes():
    """(PointCloud, PackedElementField) protobuf classes: foxglove-schemas-protobuf when installed,
    else the same messages (same names, numbers and types) built from a descriptor written here."""
    try:
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        return PointCloud, PackedElementField
    except ImportError:
        return _foxglove_classes_from_descriptor()


def _foxglove_classes_from_descriptor():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    fd = descriptor_pb2.FileDescriptorProto(
        name="foxglove/PointCloud.proto",
        package="foxglove",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )

    def msg(name, fields):
        m = fd.message_type.add(name=name)
        for i, (fname, ftype, tname, label) in enumerate(fields, 1):
            f = m.field.add(name=fname, number=i, type=ftype, label=label or F.LABEL_OPTIONAL)
            if tname:
                f.type_name = tname
        return m

    d = F.TYPE_DOUBLE
    msg("Vector3", [("x", d, None, 0), ("y", d, None, 0), ("z", d, None, 0)])
    msg("Quaternion", [("x", d, None, 0), ("y", d, None, 0), ("z", d, None, 0), ("w", d, None, 0)])
    msg(
        "Pose",
        [
            ("position", F.TYPE_MESSAGE, ".foxglove.Vector3", 0),
            ("orientation", F.TYPE_MESSAGE, ".foxglove.Quaternion", 0),
        ],
    )
    pef = msg(
        "PackedElementField",
        [
            ("name", F.TYPE_STRING, None, 0),
            ("offset", F.TYPE_FIXED32, None, 0),
            ("type", F.TYPE_ENUM, ".foxglove.PackedElementField.NumericType", 0),
        ],
    )
    enum = pef.enum_type.add(name="NumericType")
    for i, n in enumerate(
        ["UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"]
    ):
        enum.value.add(name=n, number=i)
    msg(
        "PointCloud",
        [
            ("timestamp", F.TYPE_MESSAGE, ".google.protobuf.Timestamp", 0),
            ("frame_id", F.TYPE_STRING, None, 0),
            ("pose", F.TYPE_MESSAGE, ".foxglove.Pose", 0),
            ("point_stride", F.TYPE_FIXED32, None, 0),
            ("fields", F.TYPE_MESSAGE, ".foxglove.PackedElementField", F.LABEL_REPEATED),
            ("data", F.TYPE_BYTES, None, 0),
        ],
    )
    pool = descriptor_pool.DescriptorPool()
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    pool.Add(ts)
    pool.Add(fd)
    get = message_factory.GetMessageClass
    return get(pool.FindMessageTypeByName("foxglove.PointCloud")), get(
        pool.FindMessageTypeByName("foxglove.PackedElementField")
    )


def _foxglove_fields(c: SampleCloud) -> list[tuple[str, int, int]]:
    assert not c.layout.bigendian and c.height == 1 and all(f[3] == 1 for f in c.layout.fields)
    return [(n, o, FOXGLOVE_CODES[t]) for n, t, o, _ in c.layout.fields]


def write_foxglove_protobuf_mcap(path: Path, clouds: dict[str, list[SampleCloud]]) -> dict:
    from mcap_protobuf.writer import Writer

    PointCloud, PackedElementField = foxglove_classes()
    items = _interleave(clouds, 0, 3_000_000_000, 100_000_000)
    with open(path, "wb") as f:
        w = Writer(f)
        for _, topic, t, c, seq in items:
            msg = PointCloud(frame_id=c.frame_id, point_stride=c.layout.point_step, data=c.data)
            msg.timestamp.seconds, msg.timestamp.nanos = c.stamp_ns // 10**9, c.stamp_ns % 10**9
            msg.pose.orientation.w = 1.0
            msg.pose.position.x = 0.5
            for n, o, t_ in _foxglove_fields(c):
                msg.fields.append(PackedElementField(name=n, offset=o, type=t_))
            w.write_message(topic, msg, log_time=t, publish_time=t, sequence=seq)
        w.finish()
    return _summary(items)


FOXGLOVE_JSON_SCHEMA = {
    "title": "foxglove.PointCloud",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object"},
        "frame_id": {"type": "string"},
        "pose": {"type": "object"},
        "point_stride": {"type": "integer"},
        "fields": {"type": "array"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}


def write_foxglove_json_mcap(
    path: Path, clouds: dict[str, list[SampleCloud]], type_names: bool = False
) -> dict:
    """foxglove.PointCloud as JSON through the plain mcap writer (jsonschema schema)."""
    from mcap.writer import Writer

    names = {
        v: k
        for k, v in {
            "UINT8": 1,
            "INT8": 2,
            "UINT16": 3,
            "INT16": 4,
            "UINT32": 5,
            "INT32": 6,
            "FLOAT32": 7,
            "FLOAT64": 8,
        }.items()
    }
    items = _interleave(clouds, 0, 4_000_000_000, 100_000_000)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="pytest")
        sid = w.register_schema(
            "foxglove.PointCloud", "jsonschema", json.dumps(FOXGLOVE_JSON_SCHEMA).encode()
        )
        chans = {topic: w.register_channel(topic, "json", sid) for topic in clouds}
        for _, topic, t, c, seq in items:
            msg = {
                "timestamp": {"sec": c.stamp_ns // 10**9, "nsec": c.stamp_ns % 10**9},
                "frame_id": c.frame_id,
                "pose": {
                    "position": {"x": 0, "y": 0, "z": 0},
                    "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
                },
                "point_stride": c.layout.point_step,
                "fields": [
                    {"name": n, "offset": o, "type": names[t_] if type_names else t_}
                    for n, o, t_ in _foxglove_fields(c)
                ],
                "data": base64.b64encode(c.data).decode(),
            }
            w.add_message(
                chans[topic],
                log_time=t,
                data=json.dumps(msg).encode(),
                publish_time=t,
                sequence=seq,
            )
        w.finish()
    return _summary(items)


# ------------------------------------------------------------------------------------------ rosbags writers
def _rosbags_cloud(ts, c: SampleCloud, seq: int, ros1: bool):
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    hdr = (
        T["std_msgs/msg/Header"](
            seq=seq,
            stamp=Time(sec=c.stamp_ns // 10**9, nanosec=c.stamp_ns % 10**9),
            frame_id=c.frame_id,
        )
        if ros1
        else T["std_msgs/msg/Header"](
            stamp=Time(sec=c.stamp_ns // 10**9, nanosec=c.stamp_ns % 10**9), frame_id=c.frame_id
        )
    )
    PF = T["sensor_msgs/msg/PointField"]
    return T["sensor_msgs/msg/PointCloud2"](
        header=hdr,
        height=c.height,
        width=c.width,
        fields=[PF(**d) for d in ros_fields(c)],
        is_bigendian=c.layout.bigendian,
        point_step=c.layout.point_step,
        row_step=c.row_step,
        data=np.frombuffer(c.data, dtype=np.uint8),
        is_dense=False,
    )


def write_ros1_bag(
    path: Path,
    clouds: dict[str, list[SampleCloud]],
    chatter: int = 2,
    chunk_threshold: int | None = None,
    compression: str | None = None,
) -> dict:
    """A ROS 1 bag through rosbags; ``compression`` "bz2" or "lz4" compresses its chunks."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    items = _interleave(clouds, chatter, 5_000_000_000, 100_000_000)
    w = Writer(path)
    if chunk_threshold is not None:
        w.chunk_threshold = chunk_threshold
    if compression is not None:
        w.set_compression(Writer.CompressionFormat[compression.upper()])
    with w:
        conns = {
            topic: w.add_connection(topic, "sensor_msgs/msg/PointCloud2", typestore=ts) for topic in clouds
        }
        conns["/chatter"] = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for kind, topic, t, item, seq in items:
            if kind == "cloud":
                data = ts.serialize_ros1(_rosbags_cloud(ts, item, seq, True), "sensor_msgs/msg/PointCloud2")
            else:
                data = ts.serialize_ros1(ts.types["std_msgs/msg/String"](data=item), "std_msgs/msg/String")
            w.write(conns[topic], t, data)
    return _summary(items)


def write_ros2_bag(
    path: Path,
    clouds: dict[str, list[SampleCloud]],
    storage: str = "sqlite3",
    chatter: int = 2,
    compression: str | None = None,
) -> dict:
    """A ROS 2 bag folder through rosbags; ``compression`` "file" or "message" zstd-compresses it."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    items = _interleave(clouds, chatter, 6_000_000_000, 100_000_000)
    w = _ros2_writer(Writer, path, storage)
    if compression is not None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode

        w.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with w:
        conns = {
            topic: w.add_connection(topic, "sensor_msgs/msg/PointCloud2", typestore=ts) for topic in clouds
        }
        conns["/chatter"] = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for kind, topic, t, item, seq in items:
            if kind == "cloud":
                data = ts.serialize_cdr(_rosbags_cloud(ts, item, seq, False), "sensor_msgs/msg/PointCloud2")
            else:
                data = ts.serialize_cdr(ts.types["std_msgs/msg/String"](data=item), "std_msgs/msg/String")
            w.write(conns[topic], t, data)
    return _summary(items)


def _ros2_writer(Writer, path: Path, storage: str):
    """rosbags' ROS 2 writer for ``storage``. rosbags 0.9.23 (what the ouster extra pins) writes
    sqlite3 bags only: an MCAP-storage case is skipped there, and runs wherever rosbags >= 0.10 is."""
    try:
        from rosbags.rosbag2 import StoragePlugin
    except ImportError:
        if storage == "mcap":
            import pytest

            pytest.skip("rosbags < 0.10 cannot write ROS 2 bags with MCAP storage")
        return Writer(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=9, storage_plugin=plugin)


# ------------------------------------------------------------------------------------------ readers
def read_mcap(path: Path, *, log_time_order: bool = False) -> dict:
    """Everything in an MCAP through the mcap library's own reader (indexed path); messages in file
    order, or ``log_time_order`` (ties in file order) as players and ``mcap cat`` read them."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        msgs = [
            (
                ch.topic,
                sch.name if sch else None,
                ch.message_encoding,
                m.log_time,
                m.publish_time,
                m.sequence,
                bytes(m.data),
            )
            for sch, ch, m in r.iter_messages(log_time_order=log_time_order)
        ]
        metadata = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        attachments = [
            (a.name, a.media_type, a.log_time, a.create_time, bytes(a.data)) for a in r.iter_attachments()
        ]
    return {
        "profile": header.profile,
        "library": header.library,
        "messages": msgs,
        "metadata": metadata,
        "attachments": attachments,
    }


def make_weights(path: Path, preset: str | Preset | None = None, seed: int = 0) -> Path:
    """A valid weights file of a fresh random network (tests check structure, never quality).

    By default on the 16 x 96 TINY nuScenes preset (``tests.helpers.training``: every layer and
    tensor of the nuScenes network, a fraction of its cost; the file records the preset and loads
    on it); ``MICRO_PRESET`` (8 x 32, narrow: milliseconds a scan) for tests of the code around the
    network; a name ("nuscenes", "semantickitti") for the full built-in preset.
    """
    import torch

    from harpnext import Segmenter
    from harpnext.inference.weights_file import save_weights
    from tests.helpers.training import TINY_PRESET

    torch.manual_seed(seed)
    seg = Segmenter(preset=TINY_PRESET if preset is None else preset, device="cpu")
    save_weights(seg.model, path, seg.preset)
    return path


def read_mcap_layout(path: Path) -> dict:
    """The parts of an MCAP a lossless copy must keep besides the messages, and its chunk compressions.

    Returns {"channels": {topic: (schema name, schema encoding, schema data, message encoding,
    channel metadata)}, "chunk_compression": sorted set of chunk compressions ("" = none)}.
    """
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, f"{path} has no summary"
    channels = {}
    for ch in summary.channels.values():
        sch = summary.schemas.get(ch.schema_id)
        channels[ch.topic] = (
            sch.name if sch else None,
            sch.encoding if sch else None,
            bytes(sch.data) if sch else None,
            ch.message_encoding,
            dict(ch.metadata),
        )
    compressions = sorted({ci.compression for ci in summary.chunk_indexes})
    return {"channels": channels, "chunk_compression": compressions}


def add_channel_metadata(src: Path, dst: Path, metadata: dict[str, dict[str, str]]) -> None:
    """Rewrite ``src`` into ``dst`` with the raw mcap writer, giving channels extra metadata
    (as rosbag2 does with ``offered_qos_profiles``); everything else is copied as it is."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        header = reader.get_header()
        w = Writer(g)
        w.start(profile=header.profile, library=header.library)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for sch, ch, m in reader.iter_messages(log_time_order=False):
            if sch is not None and sch.id not in schema_ids:
                schema_ids[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
            if ch.id not in channel_ids:
                channel_ids[ch.id] = w.register_channel(
                    ch.topic,
                    ch.message_encoding,
                    schema_ids.get(ch.schema_id, 0),
                    {**ch.metadata, **metadata.get(ch.topic, {})},
                )
            w.add_message(channel_ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()
