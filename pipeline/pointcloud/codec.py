"""Point-cloud codec: PointCloud2 (ROS 1, ROS 2 CDR) and foxglove.PointCloud (protobuf, JSON).

``codec_for(...)`` picks a codec from a channel's schema and message encoding. ``codec.decode(raw)``
turns one message into a :class:`Cloud`: the points as a structured numpy array laid over the
message's own bytes (no copy; organised clouds with ``row_step`` padding become a strided 2-D view).
``codec.encode(cloud, labels, scores)`` writes the same message type and encoding with every original
point byte kept in order and ``label`` (uint8, 255 = ignore) and ``score`` (float32) appended to each
point; ``point_step``/``row_step`` (``point_stride``) and the field list are updated. ``extra`` adds
more per-point fields after ``score`` (``(name, (N,) array)`` pairs: the class colours of
``pipeline/colors.py``, an ``entropy``), each aligned to its size; a name the cloud already has gets
``_pred`` appended.

ROS and foxglove number their datatypes differently; both map to numpy dtypes here.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from pipeline.errors import LogError

# PointField datatypes (sensor_msgs/PointField) and foxglove.PackedElementField.NumericType
ROS_DATATYPES: dict[int, str] = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}
FOXGLOVE_DATATYPES: dict[int, str] = {
    1: "u1",
    2: "i1",
    3: "u2",
    4: "i2",
    5: "u4",
    6: "i4",
    7: "f4",
    8: "f8",
}
_FOXGLOVE_NAMES = {
    "UINT8": 1,
    "INT8": 2,
    "UINT16": 3,
    "INT16": 4,
    "UINT32": 5,
    "INT32": 6,
    "FLOAT32": 7,
    "FLOAT64": 8,
}
_ROS_CODES = {v: k for k, v in ROS_DATATYPES.items()}
_FOXGLOVE_CODES = {v: k for k, v in FOXGLOVE_DATATYPES.items()}

#: an intensity field's names, by preference; matched without case and after CloudCompare's ``scalar_``
INTENSITY_NAMES: tuple[str, ...] = ("intensity", "i", "reflectivity", "remission", "reflectance")
ROS2_POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ROS1_POINTCLOUD2 = "sensor_msgs/PointCloud2"
FOXGLOVE_POINTCLOUD = "foxglove.PointCloud"


class CloudDecodeError(LogError):
    """A point-cloud message whose bytes or field list cannot be decoded."""


@dataclass(frozen=True)
class PointField:
    """One field of a point: name, byte offset, numpy scalar dtype (with byte order) and count."""

    name: str
    offset: int
    dtype: np.dtype
    count: int = 1


@dataclass
class Cloud:
    """One decoded cloud. ``grid`` is a (height, width) structured view over the message bytes."""

    grid: np.ndarray
    fields: tuple[PointField, ...]
    frame_id: str
    stamp_ns: int
    point_step: int
    row_step: int
    is_bigendian: bool
    raw: memoryview  # the point bytes, height * row_step long (rows may be padded)
    context: Any = field(default=None, repr=False)  # codec-specific state needed to re-encode

    @property
    def height(self) -> int:
        return self.grid.shape[0]

    @property
    def width(self) -> int:
        return self.grid.shape[1]

    @property
    def num_points(self) -> int:
        return self.grid.shape[0] * self.grid.shape[1]

    @property
    def organised(self) -> bool:
        return self.grid.shape[0] > 1

    @property
    def points(self) -> np.ndarray:
        """The points in row-major order, (N,) structured (a view unless rows are padded)."""
        return self.grid.reshape(-1)

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def column(self, name: str) -> np.ndarray:
        """One field as a flat array (first element where count > 1), native byte order."""
        col = self.grid[name]
        if col.ndim == 3:
            col = col[..., 0]
        col = col.reshape(-1)
        return col.astype(col.dtype.newbyteorder("="), copy=False)


def find_intensity(names: tuple[str, ...] | list[str]) -> str | None:
    """The intensity field, as the cloud spells it, under one of ``INTENSITY_NAMES``: exactly, else
    without regard to case or a ``scalar_`` prefix (CloudCompare's ``scalar_Intensity``)."""
    loose: dict[str, str] = {}
    for n in names:
        loose.setdefault(n.lower().removeprefix("scalar_"), n)
    for want in INTENSITY_NAMES:
        if want in names:
            return want
        if want in loose:
            return loose[want]
    return None


def intensity_names_text() -> str:
    """The names ``find_intensity`` looks for, as said in a warning."""
    return ", ".join(INTENSITY_NAMES) + " (any case, or with a scalar_ prefix)"


def xyz_intensity(cloud: Cloud, intensity: str | None, scale: float) -> np.ndarray:
    """(N,4) float32 x, y, z, intensity*scale; intensity 0 when ``intensity`` is None or not finite."""
    n = cloud.num_points
    out = np.empty((n, 4), dtype=np.float32)
    for i, name in enumerate(("x", "y", "z")):
        out[:, i] = cloud.column(name)
    if intensity is None:
        out[:, 3] = 0.0
    else:
        out[:, 3] = cloud.column(intensity)
        if scale != 1.0:
            out[:, 3] *= np.float32(scale)
        np.nan_to_num(out[:, 3], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    return out


# ---------------------------------------------------------------------------------------------- layout
def _point_dtype(fields: tuple[PointField, ...], point_step: int) -> np.dtype:
    names, formats, offsets = [], [], []
    for f in fields:
        names.append(f.name)
        formats.append(f.dtype if f.count == 1 else (f.dtype, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _make_fields(
    raw_fields: list[tuple[str, int, int, int]],
    table: dict[int, str],
    bigendian: bool,
    point_step: int,
) -> tuple[PointField, ...]:
    """Validate (name, offset, datatype, count) tuples into PointFields; rename duplicate names."""
    order = ">" if bigendian else "<"
    seen: dict[str, int] = {}
    out = []
    for name, offset, datatype, count in raw_fields:
        if datatype not in table:
            raise CloudDecodeError(f"field {name!r} has unknown datatype {datatype}")
        count = max(int(count), 1)
        dt = np.dtype(order + table[datatype])
        if offset < 0 or offset + dt.itemsize * count > point_step:
            raise CloudDecodeError(
                f"field {name!r} (offset {offset}, {count} x {dt.itemsize} bytes) "
                f"does not fit in a point of {point_step} bytes"
            )
        key = name or "_"
        if key in seen:
            seen[key] += 1
            key = f"{key}_{seen[key]}"
        seen.setdefault(key, 0)
        out.append(PointField(key, int(offset), dt, count))
    names = [f.name for f in out]
    for req in ("x", "y", "z"):
        if req not in names:
            raise CloudDecodeError(f"cloud has no {req!r} field (fields: {', '.join(names) or 'none'})")
        if out[names.index(req)].count != 1:
            raise CloudDecodeError(f"field {req!r} has count > 1")
    return tuple(out)


def _grid(
    buf: memoryview,
    fields: tuple[PointField, ...],
    height: int,
    width: int,
    point_step: int,
    row_step: int,
) -> np.ndarray:
    if point_step <= 0 and width * height > 0:
        raise CloudDecodeError(f"point_step {point_step} is not positive")
    if width * height > 0:
        if row_step < width * point_step:
            raise CloudDecodeError(f"row_step {row_step} < width {width} x point_step {point_step}")
        need = (height - 1) * row_step + width * point_step
        if len(buf) < need:
            raise CloudDecodeError(f"data holds {len(buf)} bytes, {height}x{width} points need {need}")
    dt = _point_dtype(fields, max(point_step, 1))
    if width * height == 0:
        return np.zeros((height, width), dtype=dt)
    return np.ndarray(shape=(height, width), dtype=dt, buffer=buf, strides=(row_step, point_step))


def labelled_layout(cloud: Cloud) -> tuple[int, int, int]:
    """(label offset, score offset, new point_step): label after the old point, score 4-aligned."""
    label_off = cloud.point_step
    score_off = (label_off + 1 + 3) // 4 * 4
    return label_off, score_off, score_off + 4


def output_field_names(cloud: Cloud) -> tuple[str, str]:
    """``label``/``score``, or ``label_pred``/``score_pred`` when the cloud already has them."""
    names = set(cloud.field_names)
    if "label" in names or "score" in names:
        return "label_pred", "score_pred"
    return "label", "score"


ExtraFields = tuple[tuple[str, np.ndarray], ...] | list[tuple[str, np.ndarray]]


def extra_layout(cloud: Cloud, extra: ExtraFields) -> tuple[list[tuple[str, int, np.dtype]], int]:
    """(name, offset, dtype) of each extra field after label and score, and the new point step."""
    _, _, pos = labelled_layout(cloud)
    taken = set(cloud.field_names) | set(output_field_names(cloud))
    out = []
    for name, values in extra:
        dt = np.dtype(np.asarray(values).dtype.str[1:])
        pos = (pos + dt.itemsize - 1) // dt.itemsize * dt.itemsize
        out.append((name + "_pred" if name in taken else name, pos, dt))
        pos += dt.itemsize
    return out, (pos + 3) // 4 * 4


def labelled_bytes(
    cloud: Cloud, labels: np.ndarray, scores: np.ndarray, extra: ExtraFields = ()
) -> tuple[np.ndarray, int]:
    """Dense point bytes of the labelled cloud (original point bytes + label + score + extra) and its step."""
    n = cloud.num_points
    labels = np.asarray(labels, dtype=np.uint8).reshape(-1)
    scores = np.asarray(scores, dtype=np.float32).reshape(-1)
    if labels.shape[0] != n or scores.shape[0] != n:
        raise ValueError(f"{labels.shape[0]} labels / {scores.shape[0]} scores for {n} points")
    label_off, score_off, step = labelled_layout(cloud)
    extra_fields, step = extra_layout(cloud, extra) if extra else ([], step)
    out = np.zeros((cloud.height, cloud.width, step), dtype=np.uint8)
    if n:
        src = np.ndarray(
            shape=(cloud.height, cloud.width, cloud.point_step),
            dtype=np.uint8,
            buffer=cloud.raw,
            strides=(cloud.row_step, cloud.point_step, 1),
        )
        out[:, :, : cloud.point_step] = src
        flat = out.reshape(n, step)
        # the appended fields are filled as one packed record array, then copied in with one strided write
        order: Literal["<", ">"] = ">" if cloud.is_bigendian else "<"
        base = cloud.point_step
        formats: list[str | np.dtype] = ["u1", order + "f4"]
        formats += [dt.newbyteorder(order) for _, _, dt in extra_fields]
        offsets = [label_off - base, score_off - base] + [off - base for _, off, _ in extra_fields]
        tail = np.zeros(
            n,
            dtype=np.dtype(
                {
                    "names": [f"f{i}" for i in range(len(formats))],
                    "formats": formats,
                    "offsets": offsets,
                    "itemsize": step - base,
                }
            ),
        )
        tail["f0"], tail["f1"] = labels, scores
        for i, (_, values) in enumerate(extra, start=2):
            tail[f"f{i}"] = np.asarray(values).reshape(-1)
        flat[:, base:] = tail.view(np.uint8).reshape(n, step - base)
    return out.reshape(-1), step


# ------------------------------------------------------------------------------------------ byte readers
class _Reader:
    """Sequential reader over a message buffer; ``align`` implements CDR alignment from ``origin``."""

    def __init__(self, buf: memoryview, pos: int, little: bool, cdr: bool):
        self.buf, self.pos, self.cdr, self.origin = buf, pos, cdr, pos
        self.e = "<" if little else ">"

    def align(self, n: int) -> None:
        if self.cdr:
            self.pos += (-(self.pos - self.origin)) % n

    def _unpack(self, fmt: str, size: int) -> Any:
        self.align(size)
        end = self.pos + size
        if end > len(self.buf):
            raise CloudDecodeError(f"message ends after {len(self.buf)} bytes, inside its header")
        (v,) = struct.unpack_from(self.e + fmt, self.buf, self.pos)
        self.pos = end
        return v

    def u8(self) -> int:
        return self._unpack("B", 1)

    def u32(self) -> int:
        return self._unpack("I", 4)

    def i32(self) -> int:
        return self._unpack("i", 4)

    def string(self) -> str:
        n = self.u32()
        end = self.pos + n
        if end > len(self.buf):
            raise CloudDecodeError("string runs past the end of the message")
        raw = bytes(self.buf[self.pos : end])
        self.pos = end
        if self.cdr:
            raw = raw.rstrip(b"\x00")
        return raw.decode("utf-8", errors="replace")

    def blob(self) -> memoryview:
        n = self.u32()
        end = self.pos + n
        if end > len(self.buf):
            raise CloudDecodeError(
                f"data array claims {n} bytes, message has {len(self.buf) - self.pos} left"
            )
        out = self.buf[self.pos : end]
        self.pos = end
        return out


class _Writer:
    def __init__(self, prefix: bytes | memoryview, little: bool, cdr: bool, origin: int):
        self.out = bytearray(prefix)
        self.e = "<" if little else ">"
        self.cdr, self.origin = cdr, origin

    def align(self, n: int) -> None:
        if self.cdr:
            self.out += b"\x00" * ((-(len(self.out) - self.origin)) % n)

    def pack(self, fmt: str, size: int, v: int | float | bool) -> None:
        self.align(size)
        self.out += struct.pack(self.e + fmt, v)

    def u8(self, v: int) -> None:
        self.pack("B", 1, v)

    def u32(self, v: int) -> None:
        self.pack("I", 4, v)

    def string(self, s: str) -> None:
        raw = s.encode() + (b"\x00" if self.cdr else b"")
        self.u32(len(raw))
        self.out += raw

    def blob(self, data: np.ndarray) -> None:
        mv = data.data.cast("B")
        self.u32(len(mv))
        self.out += mv


# ------------------------------------------------------------------------------------------ PointCloud2
@dataclass
class _PointCloud2Context:
    prefix: memoryview  # message bytes up to the field list: (CDR header,) header, height, width
    little: bool
    origin: int
    is_dense: int


class PointCloud2Codec:
    """sensor_msgs/PointCloud2 in ROS 1 serialization (``cdr=False``) or ROS 2 CDR (``cdr=True``)."""

    def __init__(self, cdr: bool):
        self.cdr = cdr
        self.kind = "ros2" if cdr else "ros1"

    def decode(self, data: bytes | memoryview) -> Cloud:
        buf = memoryview(data).cast("B")
        if self.cdr:
            if len(buf) < 4:
                raise CloudDecodeError("message shorter than its CDR header")
            rep = buf[1]
            if buf[0] != 0 or rep not in (0, 1):
                raise CloudDecodeError(f"unsupported CDR representation 0x{buf[0]:02x}{rep:02x}")
            r = _Reader(buf, 4, little=(rep == 1), cdr=True)
            sec, nsec = r.i32(), r.u32()
        else:
            r = _Reader(buf, 0, little=True, cdr=False)
            r.u32()  # seq
            sec, nsec = r.u32(), r.u32()
        frame_id = r.string()
        height, width = r.u32(), r.u32()
        prefix_end = r.pos
        nfields = r.u32()
        if nfields > 4096:
            raise CloudDecodeError(f"implausible field count {nfields}")
        raw_fields = []
        for _ in range(nfields):
            name = r.string()
            offset = r.u32()
            datatype = r.u8()
            count = r.u32()
            raw_fields.append((name, offset, datatype, count))
        big = bool(r.u8())
        point_step, row_step = r.u32(), r.u32()
        blob = r.blob()
        is_dense = r.u8() if r.pos < len(buf) else 1
        fields = _make_fields(raw_fields, ROS_DATATYPES, big, point_step)
        grid = _grid(blob, fields, height, width, point_step, row_step)
        ctx = _PointCloud2Context(buf[:prefix_end], r.e == "<", r.origin, is_dense)
        return Cloud(
            grid=grid,
            fields=fields,
            frame_id=frame_id,
            stamp_ns=int(sec) * 1_000_000_000 + int(nsec),
            point_step=point_step,
            row_step=row_step,
            is_bigendian=big,
            raw=blob,
            context=ctx,
        )

    def encode(self, cloud: Cloud, labels: np.ndarray, scores: np.ndarray, extra: ExtraFields = ()) -> bytes:
        ctx = cloud.context
        data, step = labelled_bytes(cloud, labels, scores, extra)
        label_name, score_name = output_field_names(cloud)
        label_off, score_off, _ = labelled_layout(cloud)
        added = [(label_name, label_off, 2), (score_name, score_off, 7)]
        added += [(n, off, _ROS_CODES[dt.str[1:]]) for n, off, dt in extra_layout(cloud, extra)[0]]
        w = _Writer(ctx.prefix, ctx.little, self.cdr, ctx.origin)
        w.u32(len(cloud.fields) + len(added))
        for f in cloud.fields:
            w.string(f.name)
            w.u32(f.offset)
            w.u8(_ROS_CODES[f.dtype.str[1:]])
            w.u32(f.count)
        for name, off, code in added:
            w.string(name)
            w.u32(off)
            w.u8(code)
            w.u32(1)
        w.u8(int(cloud.is_bigendian))
        w.u32(step)
        w.u32(step * cloud.width)
        w.blob(data)
        w.u8(ctx.is_dense)
        return bytes(w.out)


# ------------------------------------------------------------------------------------- foxglove.PointCloud
class FoxgloveProtobufCodec:
    """foxglove.PointCloud in protobuf, with the message class built from the channel's schema."""

    kind = "foxglove-protobuf"

    def __init__(self, schema_name: str, schema_data: bytes):
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        fds = descriptor_pb2.FileDescriptorSet()
        try:
            fds.ParseFromString(bytes(schema_data))
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            self._cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
        except Exception as exc:
            raise CloudDecodeError(
                f"cannot build protobuf type {schema_name} from its schema: {exc}"
            ) from exc

    def decode(self, data: bytes | memoryview) -> Cloud:
        msg = self._cls()
        try:
            msg.ParseFromString(bytes(data))
        except Exception as exc:
            raise CloudDecodeError(f"cannot parse protobuf message: {exc}") from exc
        raw_fields = [(f.name, f.offset, int(f.type), 1) for f in msg.fields]
        stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
        return _foxglove_cloud(msg.data, raw_fields, msg.point_stride, msg.frame_id, stamp, msg)

    def encode(self, cloud: Cloud, labels: np.ndarray, scores: np.ndarray, extra: ExtraFields = ()) -> bytes:
        data, step = labelled_bytes(cloud, labels, scores, extra)
        msg = self._cls()
        msg.CopyFrom(cloud.context)
        msg.point_stride = step
        for name, off, code in _foxglove_added(cloud, extra):
            f = msg.fields.add()
            f.name, f.offset, f.type = name, off, code
        msg.data = data.tobytes()
        return msg.SerializeToString()


class FoxgloveJsonCodec:
    """foxglove.PointCloud in JSON encoding (``data`` base64, ``type`` a number or an enum name)."""

    kind = "foxglove-json"

    def decode(self, data: bytes | memoryview) -> Cloud:
        try:
            msg = json.loads(bytes(data))
            raw = base64.b64decode(msg.get("data", ""), validate=False)
            raw_fields = []
            for f in msg.get("fields", []):
                t = f.get("type", 0)
                t = _FOXGLOVE_NAMES.get(t, 0) if isinstance(t, str) else int(t)
                raw_fields.append((str(f.get("name", "")), int(f.get("offset", 0)), t, 1))
            ts = msg.get("timestamp") or {}
            stamp = int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))
            stride = int(msg.get("point_stride", 0))
            frame_id = str(msg.get("frame_id", ""))
        except CloudDecodeError:
            raise
        except Exception as exc:
            raise CloudDecodeError(f"cannot parse JSON foxglove.PointCloud: {exc}") from exc
        return _foxglove_cloud(raw, raw_fields, stride, frame_id, stamp, msg)

    def encode(self, cloud: Cloud, labels: np.ndarray, scores: np.ndarray, extra: ExtraFields = ()) -> bytes:
        data, step = labelled_bytes(cloud, labels, scores, extra)
        msg = dict(cloud.context)
        msg["point_stride"] = step
        msg["fields"] = [
            *list(msg.get("fields", [])),
            *({"name": n, "offset": off, "type": code} for n, off, code in _foxglove_added(cloud, extra)),
        ]
        msg["data"] = base64.b64encode(data.tobytes()).decode("ascii")
        return json.dumps(msg, separators=(",", ":")).encode()


def _foxglove_added(cloud: Cloud, extra: ExtraFields) -> list[tuple[str, int, int]]:
    """(name, offset, foxglove type) of the fields the labelled cloud adds."""
    label_name, score_name = output_field_names(cloud)
    label_off, score_off, _ = labelled_layout(cloud)
    added = [(label_name, label_off, 1), (score_name, score_off, 7)]
    return added + [(n, off, _FOXGLOVE_CODES[dt.str[1:]]) for n, off, dt in extra_layout(cloud, extra)[0]]


def _foxglove_cloud(
    raw: bytes | memoryview,
    raw_fields: list[tuple[str, int, int, int]],
    stride: int,
    frame_id: str,
    stamp: int,
    ctx: Any,
) -> Cloud:
    """A foxglove.PointCloud's points as an unorganised Cloud; ``ctx`` the message, kept to re-encode."""
    buf = memoryview(raw).cast("B")
    fields = _make_fields(raw_fields, FOXGLOVE_DATATYPES, False, stride)
    n = len(buf) // stride if stride > 0 else 0
    if stride > 0 and len(buf) % stride:
        raise CloudDecodeError(f"data length {len(buf)} is not a multiple of point_stride {stride}")
    grid = _grid(buf, fields, 1, n, stride, n * stride)
    return Cloud(
        grid=grid,
        fields=fields,
        frame_id=frame_id,
        stamp_ns=stamp,
        point_step=stride,
        row_step=n * stride,
        is_bigendian=False,
        raw=buf,
        context=ctx,
    )


Codec = PointCloud2Codec | FoxgloveProtobufCodec | FoxgloveJsonCodec


def is_pointcloud_schema(schema_name: str) -> bool:
    """True for the message types the codec handles."""
    return schema_name in (ROS2_POINTCLOUD2, ROS1_POINTCLOUD2, FOXGLOVE_POINTCLOUD)


def codec_for(
    schema_name: str, schema_encoding: str, schema_data: bytes, message_encoding: str
) -> Codec | None:
    """The codec for a channel, or None if it carries no point cloud we handle."""
    if schema_name in (ROS2_POINTCLOUD2, ROS1_POINTCLOUD2):
        if message_encoding == "cdr":
            return PointCloud2Codec(cdr=True)
        if message_encoding == "ros1":
            return PointCloud2Codec(cdr=False)
        return None
    if schema_name == FOXGLOVE_POINTCLOUD:
        if message_encoding == "protobuf":
            return FoxgloveProtobufCodec(schema_name, schema_data)
        if message_encoding == "json":
            return FoxgloveJsonCodec()
    return None
