"""The scan assembler: packet messages of a log in, synthetic PointCloud2 cloud records out.

The label job and ``harpnext info`` hand it every record. A ``VelodyneScan`` message becomes one
cloud; Ouster ``PacketMsg`` packets are batched into one cloud per complete frame, with the sensor
metadata taken from ``--sensor-metadata`` or from the log's own metadata topic (std_msgs/String
JSON, as ouster-ros publishes it; the one in the packet topic's namespace is preferred).

Each cloud is a ``MessageRecord`` on a synthetic channel with the packet topic's name, a
PointCloud2 schema and the packet channel's message encoding (so ROS 1 logs get ROS 1 clouds and
ROS 2 logs CDR clouds), stamped with the log time of the packet that completed the rotation. The
labelled clouds therefore land on ``<packet topic>/labelled``. Synthetic channel and schema ids are
negative: they never collide with a log's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

from pipeline.errors import LogError
from pipeline.packets.base import Rotation, SensorDescription
from pipeline.packets.cloud_message import encode_pointcloud2, pointcloud2_schema
from pipeline.packets.messages import deserialize, is_string_schema, packet_kind, undecoded_packets
from pipeline.records import ChannelInfo, MessageRecord, Record

if TYPE_CHECKING:  # the decoders' modules load when a packet topic is met
    from pipeline.packets.ouster import OusterDecoder
    from pipeline.packets.velodyne import VelodyneScanDecoder
    from pipeline.packets.velodyne_settings import VelodyneSettings

_MAX_WAITING_PACKETS = 20_000  # Ouster packets held while the metadata topic has not appeared yet


def _namespace(topic: str) -> str:
    return topic.rstrip("/").rsplit("/", 1)[0]


def _looks_like_ouster_metadata(text: str) -> bool:
    return text.lstrip().startswith("{") and (
        "beam_altitude_angles" in text or "lidar_data_format" in text or "data_format" in text
    )


def read_metadata_file(path: Path) -> str:
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: cannot read the sensor metadata: {exc}") from exc


@dataclass
class _PacketTopic:
    """A packet channel (``source``), the synthetic cloud channel it becomes, and its decoder.

    ``kind`` says the decoder's type: a VelodyneScanDecoder from the start for 'velodyne', an
    OusterDecoder once the sensor metadata is known for 'ouster' (its packets wait until then).
    """

    kind: str
    source: ChannelInfo
    channel: ChannelInfo
    decoder: VelodyneScanDecoder | OusterDecoder | None = None
    waiting: list[tuple[bytes, int, int, int]] = field(default_factory=list)
    clouds: int = 0
    frame_id: str = ""


class ScanAssembler:
    """Turns packet records into cloud records; every other record passes untouched."""

    def __init__(
        self,
        *,
        sensor_metadata: str | None = None,
        note: Callable[[str], None] = lambda text: None,
        topics: set[str] | None = None,
        velodyne: VelodyneSettings | None = None,
    ):
        self.sensor_metadata = sensor_metadata
        self.velodyne = velodyne  # the Velodyne model, calibration and range window (None: defaults)
        self.note = note
        self.topics = topics  # only these packet topics (None: all)
        self._packets: dict[int, _PacketTopic | None] = {}
        self._metadata: dict[str, str] = {}  # namespace -> JSON seen on a metadata topic

    # -------------------------------------------------------------------------------- public
    def is_packet_channel(self, ch: ChannelInfo) -> bool:
        return packet_kind(ch.schema_name) is not None

    def expand(self, rec: Record) -> list[MessageRecord]:
        """The cloud records that ``rec`` completes (usually none); ``rec`` itself is not included."""
        if not isinstance(rec, MessageRecord):
            return []
        ch = rec.channel
        if is_string_schema(ch.schema_name) and "metadata" in ch.topic:
            self._read_metadata(rec)
            return self._release(_namespace(ch.topic))
        pt = self._topic(ch)
        if pt is None:
            return []
        if pt.kind == "velodyne":
            return self._velodyne(pt, rec)
        return self._ouster(pt, rec)

    def finish(self) -> list[MessageRecord]:
        """Clouds still held at the end of the log; refuses Ouster packets that never got metadata."""
        out: list[MessageRecord] = []
        for pt in self._packets.values():
            if pt is None:
                continue
            if pt.kind == "ouster" and pt.decoder is None and pt.waiting:
                raise LogError(
                    f"{pt.source.topic}: Ouster packets but no sensor metadata (no metadata topic "
                    "with the sensor's JSON in the log)",
                    hint="pass --sensor-metadata FILE.json",
                )
            if pt.decoder is not None:
                out += self._records(pt, pt.decoder.finish(), None)
        return out

    def describe(self) -> dict[str, SensorDescription]:
        """Packet topic -> sensor description, for the topics decoded so far."""
        return {
            pt.source.topic: pt.decoder.describe()
            for pt in self._packets.values()
            if pt is not None and pt.decoder is not None and pt.clouds
        }

    # ------------------------------------------------------------------------------- helpers
    def _topic(self, ch: ChannelInfo) -> _PacketTopic | None:
        if ch.id in self._packets:
            return self._packets[ch.id]
        kind = packet_kind(ch.schema_name)
        pt = None
        why = undecoded_packets(ch.schema_name)
        if why is not None and (self.topics is None or ch.topic in self.topics):
            self.note(f"{ch.topic}: {why}")
        if kind is not None and (self.topics is None or ch.topic in self.topics):
            if ch.message_encoding not in ("ros1", "cdr"):
                raise LogError(
                    f"{ch.topic}: {ch.schema_name} in {ch.message_encoding!r} encoding; "
                    "packets are read in ros1 or cdr"
                )
            synthetic = ChannelInfo(
                -(ch.id + 1), ch.topic, ch.message_encoding, pointcloud2_schema(ch.message_encoding), {}
            )
            pt = _PacketTopic(kind, ch, synthetic)
            if kind == "velodyne":
                from pipeline.packets.velodyne import VelodyneScanDecoder

                pt.decoder = VelodyneScanDecoder(self.velodyne, note=self._topic_note(ch.topic))
        self._packets[ch.id] = pt
        return pt

    def _topic_note(self, topic: str) -> Callable[[str], None]:
        return lambda text: self.note(f"{topic}: {text}")

    def _records(
        self, pt: _PacketTopic, rotations: list[Rotation], rec: MessageRecord | None
    ) -> list[MessageRecord]:
        """The cloud records of ``rotations``, at the times of ``rec`` (else each rotation's stamp)."""
        out = []
        for rot in rotations:
            data = encode_pointcloud2(
                rot, frame_id=pt.frame_id, message_encoding=pt.channel.message_encoding, seq=pt.clouds
            )
            t = rec.log_time if rec is not None else rot.stamp_ns
            pub = rec.publish_time if rec is not None else t
            out.append(MessageRecord(pt.channel, t, pub, pt.clouds, data))
            pt.clouds += 1
        return out

    def _decode_error(self, pt: _PacketTopic, rec: MessageRecord, exc: Exception) -> LogError:
        msg = " ".join(str(exc).split()) or exc.__class__.__name__
        return LogError(
            f"cannot decode the {pt.source.schema_name} message on {pt.source.topic} at log time "
            f"{rec.log_time}: {msg}"
        )

    def _velodyne(self, pt: _PacketTopic, rec: MessageRecord) -> list[MessageRecord]:
        try:
            msg = deserialize(rec.data, pt.source.schema_name, pt.source.message_encoding)
        except Exception as exc:  # rosbags raises several types on malformed bytes
            raise self._decode_error(pt, rec, exc) from exc
        pt.frame_id = pt.frame_id or msg.header.frame_id
        packets = [(p.stamp.sec + p.stamp.nanosec * 1e-9, p.data) for p in msg.packets if len(p.data) == 1206]
        return self._records(pt, cast("VelodyneScanDecoder", pt.decoder).add(packets), rec)

    def _ouster(self, pt: _PacketTopic, rec: MessageRecord) -> list[MessageRecord]:
        try:
            buf = deserialize(rec.data, pt.source.schema_name, pt.source.message_encoding).buf
        except Exception as exc:  # rosbags raises several types on malformed bytes
            raise self._decode_error(pt, rec, exc) from exc
        if pt.decoder is None:
            meta = self.sensor_metadata or self._metadata_for(pt.source.topic)
            if meta is None:
                if len(pt.waiting) >= _MAX_WAITING_PACKETS:
                    raise LogError(
                        f"{pt.source.topic}: {len(pt.waiting)} Ouster packets and no sensor metadata yet",
                        hint="pass --sensor-metadata FILE.json",
                    )
                pt.waiting.append((bytes(buf), rec.log_time, rec.publish_time, rec.sequence))
                return []
            self._start_ouster(pt, meta)
        rots = cast("OusterDecoder", pt.decoder).add(buf, rec.log_time)
        return self._records(pt, rots, rec)

    def _start_ouster(self, pt: _PacketTopic, meta: str) -> OusterDecoder:
        from pipeline.packets.ouster import OusterDecoder

        decoder = OusterDecoder(meta, where=f"sensor metadata for {pt.source.topic}")
        pt.decoder = decoder
        pt.frame_id = pt.frame_id or "os_lidar"
        return decoder

    def _metadata_for(self, topic: str) -> str | None:
        ns = _namespace(topic)
        if ns in self._metadata:
            return self._metadata[ns]
        return next(iter(self._metadata.values()), None)

    def _read_metadata(self, rec: MessageRecord) -> None:
        try:
            text = deserialize(rec.data, rec.channel.schema_name, rec.channel.message_encoding).data
        except Exception:  # noqa: BLE001 - a String topic that is not ours; it is still copied
            return
        if _looks_like_ouster_metadata(text):
            self._metadata.setdefault(_namespace(rec.channel.topic), text)

    def _release(self, ns: str) -> list[MessageRecord]:
        """Decode the Ouster packets that waited for metadata, now that some has arrived."""
        out: list[MessageRecord] = []
        for pt in self._packets.values():
            if pt is None or pt.kind != "ouster" or pt.decoder is not None or not pt.waiting:
                continue
            meta = self.sensor_metadata or self._metadata_for(pt.source.topic)
            if meta is None:
                continue
            decoder = self._start_ouster(pt, meta)
            waiting, pt.waiting = pt.waiting, []
            for data, t, pub, seq in waiting:
                rec = MessageRecord(pt.source, t, pub, seq, data)
                out += self._records(pt, decoder.add(data, t), rec)
        return out
