"""``harpnext info``: what a log holds, and how its LiDAR clouds look to the labeller.

One streaming pass: every message is counted; every cloud's header is parsed (points per scan);
the first few clouds of each LiDAR topic are analysed for beams and vertical field of view.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import CorruptLogError, LogError
from pipeline.info.geometry import elevation_deg
from pipeline.info.preset_advice import best_preset, cloud_beams
from pipeline.packets import MissingExtraError, is_packet_schema, packet_kind
from pipeline.packets.assembler import ScanAssembler, read_metadata_file
from pipeline.packets.messages import is_ouster_imu_packet
from pipeline.packets.ouster import require_sdk
from pipeline.packets.velodyne_settings import VelodyneSettings
from pipeline.pointcloud import (
    Cloud,
    CloudDecodeError,
    Codec,
    codec_for,
    find_intensity,
    is_pointcloud_schema,
)
from pipeline.pointcloud.intensity import source_range
from pipeline.sources import (
    AttachmentRecord,
    ChannelInfo,
    MessageRecord,
    MetadataRecord,
    Record,
    Source,
    open_source,
)
from pipeline.tf.messages import add_tf_record, is_tf_record
from pipeline.tf.tree import TfBuffer

ANALYSED_SCANS = 3


class _Lidar:
    """One LiDAR topic's figures: points per scan, fields and shape, and the first scans' geometry."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self.sizes: list[int] = []
        self.fields: list[dict[str, Any]] | None = None
        self.organised = False
        self.shape: list[int] | None = None
        self.elev: list[np.ndarray] = []
        #: (beams, how) of the first scan, as the label job's preset-fit warning counts them
        self.beams: tuple[int | None, str | None] = (None, None)
        self.intensity: dict[str, Any] | None = None  # the labeller's intensity rule, from the first scan
        self.errors = 0

    def add(self, data: bytes | memoryview) -> None:
        """Decode one cloud message and count it; analyse its geometry while few scans are analysed."""
        try:
            cloud = self.codec.decode(data)
        except CloudDecodeError:
            self.errors += 1
            return
        self.sizes.append(cloud.num_points)
        self.organised |= cloud.organised
        if self.fields is None:
            self.fields = [
                {
                    "name": f.name,
                    "offset": f.offset,
                    "type": f.dtype.name,
                    "count": f.count,
                    "endianness": "big" if f.dtype.byteorder == ">" else "little",
                }
                for f in cloud.fields
            ]
            self.shape = [cloud.height, cloud.width]
            self.intensity = _intensity_entry(cloud)
        if len(self.elev) < ANALYSED_SCANS and cloud.num_points:
            xyz = np.stack([cloud.column(c).astype(np.float64) for c in "xyz"], 1)
            self.elev.append(elevation_deg(xyz))
            if len(self.elev) == 1:
                self.beams = cloud_beams(cloud, xyz)

    def report(self) -> dict[str, Any]:
        """The topic's ``cloud`` entry; the first scan's beams by ``cloud_beams``, as ``label`` counts."""
        sizes = np.array(self.sizes or [0])
        elev = np.concatenate(self.elev) if self.elev else np.zeros(0)
        beams, how = self.beams
        up = float(np.percentile(elev, 99.9)) if elev.size else None
        down = float(np.percentile(elev, 0.1)) if elev.size else None
        return {
            "points_per_scan": {
                "min": int(sizes.min()),
                "median": float(np.median(sizes)),
                "max": int(sizes.max()),
            },
            "fields": self.fields or [],
            "organised": bool(self.organised),
            "first_shape": self.shape,
            "beams": beams,
            "beams_from": how if beams else None,
            "vertical_fov_deg": {"up": up, "down": down} if up is not None else None,
            "best_preset": best_preset(beams, up, down),
            "intensity": self.intensity,
            "undecodable_messages": self.errors,
        }


def _intensity_entry(cloud: Cloud) -> dict[str, Any]:
    """The intensity field the labeller would use, its values and the rule that reads them."""
    name = find_intensity(cloud.field_names)
    if name is None:
        return {"field": None, "rule": "none: labelled with intensity 0", "fits": False}
    found = source_range(cloud.column(name))
    return {
        "field": name,
        "min": found.low,
        "max": found.high,
        "full_scale": found.full_scale,
        "rule": found.reason,
        "fits": found.fits,
    }


def _records_until_damage(source: Source, salvage: bool, damage: list[str]) -> Iterator[Record]:
    """The source's records; with ``salvage``, a corrupt log ends the stream and says where in ``damage``."""
    try:
        yield from source.records()
    except CorruptLogError as exc:
        if not salvage:
            raise
        damage.append(exc.where or str(exc))


def _topic_entry(ch: ChannelInfo) -> dict[str, Any]:
    """A topic's line in the result before its messages are counted."""
    return {
        "topic": ch.topic,
        "type": ch.schema_name,
        "schema_encoding": ch.schema.encoding if ch.schema else "",
        "message_encoding": ch.message_encoding,
        "count": 0,
        "lidar": False,
    }


@dataclass
class _Inspection:
    """What one pass over a log gathers: message counts and times per topic, LiDAR analyses, TF."""

    assembler: ScanAssembler
    topics: dict[int, dict[str, Any]] = field(default_factory=dict)  # channel id -> topic entry
    lidars: dict[int, _Lidar] = field(default_factory=dict)  # cloud channels by id
    packet_notes: dict[str, str] = field(default_factory=dict)  # packet topic -> why it is not decoded
    packet_lidars: dict[str, _Lidar] = field(default_factory=dict)  # clouds assembled from packets
    t_min: int | None = None
    t_max: int | None = None
    messages: int = 0
    metadata: list[str] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)
    tf: TfBuffer = field(default_factory=TfBuffer)

    def add(self, rec: Record) -> None:
        """Count one record; analyse it when it is a cloud, TF, or a LiDAR packet."""
        if isinstance(rec, MetadataRecord):
            self.metadata.append(rec.name)
            return
        if isinstance(rec, AttachmentRecord):
            self.attachments.append(rec.name)
            return
        assert isinstance(rec, MessageRecord)
        self.messages += 1
        self.t_min = rec.log_time if self.t_min is None else min(self.t_min, rec.log_time)
        self.t_max = rec.log_time if self.t_max is None else max(self.t_max, rec.log_time)
        ch = rec.channel
        entry = self.topics.get(ch.id)
        if entry is None:
            entry = self.topics[ch.id] = self._new_topic(ch)
        entry["count"] += 1
        if ch.id in self.lidars:
            self.lidars[ch.id].add(rec.data)
        elif is_tf_record(rec):
            add_tf_record(self.tf, rec)
        if is_ouster_imu_packet(rec.data, ch.schema_name, ch.message_encoding):
            return  # an IMU packet topic is not LiDAR, with or without the ouster extra
        if is_packet_schema(ch.schema_name):
            entry["lidar"] = True
        if ch.topic not in self.packet_notes:
            self._add_packet(rec)

    def _new_topic(self, ch: ChannelInfo) -> dict[str, Any]:
        """The entry of a topic met for the first time; a cloud topic gets its ``_Lidar``."""
        entry = _topic_entry(ch)
        if ch.schema is not None and is_pointcloud_schema(ch.schema_name):
            codec = codec_for(ch.schema_name, ch.schema.encoding, ch.schema.data, ch.message_encoding)
            if codec is not None:
                self.lidars[ch.id] = _Lidar(codec)
                entry["lidar"] = True
        return entry

    def _add_packet(self, rec: MessageRecord) -> None:
        """Feed a record to the packet assembler; analyse the rotations it completes."""
        try:
            if packet_kind(rec.channel.schema_name) == "ouster":
                require_sdk()
            clouds = self.assembler.expand(rec)
        except (MissingExtraError, LogError) as exc:
            self.packet_notes[rec.channel.topic] = str(exc)
            clouds = []
        for cloud in clouds:
            lid = self.packet_lidars.get(cloud.channel.topic)
            if lid is None:
                codec = codec_for("sensor_msgs/msg/PointCloud2", "", b"", cloud.channel.message_encoding)
                assert codec is not None  # the assembler builds ros1 or cdr PointCloud2 rotations
                lid = self.packet_lidars[cloud.channel.topic] = _Lidar(codec)
            lid.add(cloud.data)

    def sensors(self, source: Source) -> dict[str, dict[str, Any]]:
        """The LiDAR sensors by topic, from the packet decoders and the source; ends the assembler."""
        try:
            self.assembler.finish()
        except LogError as exc:
            self.packet_notes.update(
                {t: str(exc) for t in _packet_topics(self.topics) if t not in self.packet_lidars}
            )
        sensors = {t: d.as_dict() for t, d in self.assembler.describe().items()}
        sensors.update(getattr(source, "sensors", {}))
        return sensors

    def topic_entries(self, sensors: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
        """Every topic by name, with its cloud analysis, sensor and packet note where it has them."""
        out = []
        for cid, entry in sorted(self.topics.items(), key=lambda kv: kv[1]["topic"]):
            topic = entry["topic"]
            if cid in self.lidars:
                entry["cloud"] = self.lidars[cid].report()
            if topic in self.packet_lidars:
                entry["cloud"] = self.packet_lidars[topic].report()
                entry["cloud"]["rotations"] = len(self.packet_lidars[topic].sizes)
            if topic in sensors and entry["lidar"]:
                entry["sensor"] = sensors[topic]
            if topic in self.packet_notes:
                entry["packets_note"] = self.packet_notes[topic]
            out.append(entry)
        return out


def inspect_log(
    path: str | Path,
    salvage: bool = False,
    sensor_metadata: str | Path | None = None,
    *,
    velodyne: VelodyneSettings | None = None,
) -> dict[str, Any]:
    """Container, profile, duration, topics (type, encoding, count) and LiDAR details of a log.

    With ``salvage``, a truncated or corrupt log is described up to the damage (``damaged_at``).
    Packet topics (Velodyne scans, Ouster packets) are decoded into clouds and reported as LiDAR
    with their sensor (vendor, model, beams, columns per rotation, rotation rate); without the
    optional decoding library they are listed as packets with the extra to install. ``velodyne``:
    the Velodyne model and calibration to decode with (``--sensor-model``, ``--calibration``).
    """
    path = Path(path)
    with open_source(path, salvage=salvage, sensor_metadata=sensor_metadata, velodyne=velodyne) as source:
        metadata = read_metadata_file(Path(sensor_metadata)) if sensor_metadata else None
        seen = _Inspection(ScanAssembler(sensor_metadata=metadata, velodyne=velodyne))
        for rec in _records_until_damage(source, salvage, seen.damage):
            seen.add(rec)
        topics = seen.topic_entries(seen.sensors(source))
        return _result(path, source, seen, topics)


def _result(path: Path, source: Source, seen: _Inspection, topics: list[dict[str, Any]]) -> dict[str, Any]:
    """:func:`inspect_log`'s dict (its keys are the ``harpnext info --json`` output)."""
    span = (seen.t_max - seen.t_min) / 1e9 if seen.t_max is not None and seen.t_min is not None else 0.0
    return {
        "path": str(path),
        "container": source.container,
        "profile": source.profile,
        "library": source.library,
        "messages": seen.messages,
        "start_ns": seen.t_min,
        "end_ns": seen.t_max,
        "duration_s": span if seen.messages else 0.0,
        "topics": topics,
        "metadata": seen.metadata,
        "attachments": seen.attachments,
        "notes": list(getattr(source, "notes", [])),
        "damaged_at": seen.damage[0] if seen.damage else _first_damage(source),
        "damage": [
            {"start": d.start, "end": d.end, "messages_lost": d.messages_lost, "what": d.what}
            for d in getattr(source, "damage", [])
        ],
        "tf": {
            "frames": seen.tf.frames,
            "edges": [{"parent": p, "child": c, "static": st} for p, c, st in seen.tf.edges()],
        },
    }


def _first_damage(source: Source) -> str | None:
    """Where a salvaging reader met its first damaged region, or None."""
    damage = getattr(source, "damage", None)
    return f"byte {damage[0].start}" if damage else None


def _packet_topics(topics: dict[int, dict[str, Any]]) -> list[str]:
    return [e["topic"] for e in topics.values() if is_packet_schema(e["type"]) and e["lidar"]]


def format_info(info: dict[str, Any]) -> str:
    """Human-readable text of :func:`inspect_log`'s result."""
    lines = _header_lines(info)
    lines.append("topics:")
    w = max([len(t["topic"]) for t in info["topics"]] + [5])
    tw = max([len(t["type"] or "-") for t in info["topics"]] + [4])
    for t in info["topics"]:
        lines.append(
            f"  {t['topic']:<{w}}  {t['type'] or '-':<{tw}}  {t['message_encoding']:<8} "
            f"{t['count']:>7} msgs" + ("  [LiDAR]" if t["lidar"] else "")
        )
    for t in info["topics"]:
        if t.get("packets_note") and not t.get("cloud"):
            lines.append(f"LiDAR packets {t['topic']}: not decoded: {t['packets_note']}")
        if t.get("cloud"):
            lines.extend(_lidar_lines(t))
    return "\n".join(lines)


def _header_lines(info: dict[str, Any]) -> list[str]:
    """The log's lines above the topic table: container, duration, damage, notes, metadata, TF tree."""
    lines = [
        f"log:        {info['path']}",
        f"container:  {info['container']}"
        + (f" (profile {info['profile']})" if info["profile"] else "")
        + (f", written by {info['library']}" if info["library"] else ""),
        f"duration:   {info['duration_s']:.3f} s, {info['messages']} messages",
    ]
    if info.get("damage"):
        for d in info["damage"]:
            lost = "?" if d["messages_lost"] is None else d["messages_lost"]
            lines.append(
                f"damaged:    bytes {d['start']}-{d['end']} skipped ({lost} messages lost): {d['what']}"
            )
    elif info.get("damaged_at"):
        lines.append(f"damaged:    reading stopped at {info['damaged_at']}; figures cover what came before")
    lines.extend(f"note:       {note}" for note in info.get("notes", []))
    if info["metadata"]:
        lines.append(f"metadata:   {', '.join(info['metadata'])}")
    if info["attachments"]:
        lines.append(f"attachments: {', '.join(info['attachments'])}")
    edges = info.get("tf", {}).get("edges", [])
    if edges:
        lines.append(
            "tf tree:    "
            + ", ".join(f"{e['parent']} -> {e['child']}{' (static)' if e['static'] else ''}" for e in edges)
        )
    return lines


def _lidar_lines(t: dict[str, Any]) -> list[str]:
    """The lines of one LiDAR topic: sensor, points per scan, fields, organisation, beams, preset."""
    c = t["cloud"]
    pps = c["points_per_scan"]
    lines = [f"LiDAR {t['topic']}:"]
    s = t.get("sensor")
    if s:
        rate = f"{s['rotation_hz']:g} Hz" if s["rotation_hz"] else "unknown"
        lines.append(
            f"  sensor: {s['vendor']} {s['model']}, {s['beams']} beams, "
            f"{s['columns_per_rotation']} columns per rotation, rotation rate {rate} "
            f"(decoded by {s['decoder']}"
            + (f"; {c['rotations']} rotations" if "rotations" in c else "")
            + ")"
        )
    lines.append(f"  points per scan: min {pps['min']:,}, median {pps['median']:,.0f}, max {pps['max']:,}")
    lines.append(
        "  fields: "
        + ", ".join(
            f"{f['name']} {f['type']}"
            + (f"x{f['count']}" if f["count"] > 1 else "")
            + (" (BE)" if f["endianness"] == "big" else "")
            for f in c["fields"]
        )
    )
    shape = c["first_shape"]
    lines.append(
        f"  organised: {'yes' if c['organised'] else 'no'}" + (f" ({shape[0]} x {shape[1]})" if shape else "")
    )
    fov = c["vertical_fov_deg"]
    beams = f"{c['beams']} (from {c['beams_from']})" if c["beams"] else "unknown"
    lines.append(
        f"  beams (estimated): {beams}"
        + (f"; vertical FOV {fov['up']:+.1f} / {fov['down']:+.1f} deg" if fov else "")
    )
    lines.append(f"  best preset: {c['best_preset'] or 'unknown'}")
    lines.extend(_intensity_lines(c.get("intensity")))
    if c["undecodable_messages"]:
        lines.append(f"  undecodable messages: {c['undecodable_messages']}")
    return lines


def _intensity_lines(entry: dict[str, Any] | None) -> list[str]:
    """The intensity line: the field, its values and the rule; a warning where none fits."""
    if entry is None:
        return []
    if entry["field"] is None:
        return ["  intensity: none found; labelled with intensity 0 (warning)"]
    seen = "no finite values" if entry["max"] is None else f"values {entry['min']:g}..{entry['max']:g}"
    line = f"  intensity: {entry['field']}, {seen}, read as 0..{entry['full_scale']:g} ({entry['rule']})"
    return [line + ("" if entry["fits"] else "; warning: pass --intensity-scale to say the scale")]
