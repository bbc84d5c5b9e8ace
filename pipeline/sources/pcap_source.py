"""Raw LiDAR pcap files as a source of decoded point clouds.

A pcap holds UDP packets, not messages, so this source decodes them (``pipeline.packets``) and
yields one ``sensor_msgs/PointCloud2`` record (ROS 2 CDR, profile ``ros2``) per full rotation:

- Velodyne: 1206-byte data packets through ``velodyne-decoder`` (model detected from the
  packets), clouds on ``/velodyne_points``;
- Ouster: lidar packets through ``ouster-sdk`` with the sensor's metadata JSON
  (``sensor_metadata``, else ``<pcap name>.json`` beside it), organised clouds on ``/ouster/points``.

Log time is the capture time of the packet that completed the rotation. Labelling a pcap therefore
writes these clouds and their labelled copies (``/velodyne_points/labelled``, ``/ouster/points/labelled``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, cast

from pipeline.errors import CorruptLogError, LogError
from pipeline.packets.assembler import read_metadata_file
from pipeline.packets.base import Rotation
from pipeline.packets.cloud_message import encode_pointcloud2, pointcloud2_schema
from pipeline.records import ChannelInfo, MessageRecord, Record
from pipeline.sources.base import ClosingSource

if TYPE_CHECKING:  # a decoder's module loads for its vendor's pcap only
    from pipeline.packets.ouster import OusterDecoder
    from pipeline.packets.velodyne import VelodyneStreamDecoder
    from pipeline.packets.velodyne_settings import VelodyneSettings

VELODYNE_TOPIC = "/velodyne_points"
OUSTER_TOPIC = "/ouster/points"
VELODYNE_PACKET_SIZE = 1206


class PcapSource(ClosingSource):
    """A Velodyne or Ouster pcap, opened read-only and decoded front to back."""

    container = "pcap"
    profile = "ros2"

    def __init__(
        self,
        path: str | Path,
        *,
        sensor_metadata: str | Path | None = None,
        velodyne: VelodyneSettings | None = None,
    ):
        self.path = Path(path)
        self.notes: list[str] = []  # what was decided about the packets (the Velodyne model ...)
        meta_path = Path(sensor_metadata) if sensor_metadata else self.path.with_suffix(".json")
        self.metadata = read_metadata_file(meta_path) if sensor_metadata or meta_path.is_file() else None
        self.vendor = "ouster" if self.metadata is not None else "velodyne"
        settings = velodyne
        self._decoder: OusterDecoder | VelodyneStreamDecoder
        if self.metadata is not None:
            from pipeline.packets import ouster

            self._decoder = ouster.OusterDecoder(self.metadata, where=str(meta_path))
            topic, frame_id = OUSTER_TOPIC, "os_lidar"
            self.library = ouster.library_version()
        else:
            from pipeline.packets import velodyne as velodyne_packets

            self._decoder = velodyne_packets.VelodyneStreamDecoder(settings, note=self._add_note)
            topic, frame_id = VELODYNE_TOPIC, "velodyne"
            self.library = velodyne_packets.library_version()
        self.channel = ChannelInfo(1, topic, "cdr", pointcloud2_schema("cdr"), {})
        self.frame_id = frame_id
        self._size = max(self.path.stat().st_size, 1)
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close(), the source outlives a with block
        self._clouds = 0
        self._packets = 0
        self._velodyne_packets = 0  # of the data packet size
        if self.vendor == "velodyne":
            self._probe_velodyne(settings)

    @property
    def sensors(self) -> dict[str, dict]:
        """Topic -> sensor description (vendor, model, beams, columns, rotation rate)."""
        if not self._clouds:
            return {}
        return {self.channel.topic: self._decoder.describe().as_dict()}

    def _add_note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def _probe_velodyne(self, settings: VelodyneSettings | None) -> None:
        """Decide the model from the first packets now, so that its notes come before any cloud."""
        from pipeline.packets.velodyne import VelodyneStreamDecoder

        probe = VelodyneStreamDecoder(settings, note=self._add_note)
        with open(self.path, "rb") as fh, contextlib.suppress(LogError):  # records() reports it
            for stamp, data in self._velodyne_packets_of(fh, probe=True):
                probe.add(stamp, data)
                if probe.model is not None:
                    break

    def _cloud(self, rot: Rotation, log_time: int) -> MessageRecord:
        data = encode_pointcloud2(rot, frame_id=self.frame_id, message_encoding="cdr")
        rec = MessageRecord(self.channel, log_time, log_time, self._clouds, data)
        self._clouds += 1
        return rec

    def _packets_velodyne(self) -> Iterator[tuple[float, bytes]]:
        yield from self._velodyne_packets_of(self._file)

    def _velodyne_packets_of(self, fh: BinaryIO, probe: bool = False) -> Iterator[tuple[float, bytes]]:
        """(capture stamp, 1206 bytes) of every Velodyne data packet in the pcap open as ``fh``;
        ``probe``: a look at the head only, which counts nothing and stops quietly at damage."""
        import dpkt

        try:
            reader = dpkt.pcap.Reader(fh)
        except Exception as exc:  # dpkt raises ValueError / its own errors on a bad header
            raise LogError(f"{self.path}: not a readable pcap: {exc}") from exc
        it = iter(reader)
        while True:
            try:
                stamp, buf = next(it)
            except StopIteration:
                return
            except Exception as exc:  # a truncated record
                if probe:
                    return
                raise CorruptLogError(
                    f"{self.path}: the pcap breaks after packet {self._packets}: {exc}",
                    where=f"packet {self._packets + 1}",
                    hint="rerun with --salvage to keep every rotation before the damage",
                ) from exc
            self._packets += 0 if probe else 1
            try:
                data = dpkt.ethernet.Ethernet(buf)
            except dpkt.dpkt.UnpackError:
                continue
            while hasattr(data, "data") and not isinstance(data, bytes | bytearray):
                data = data.data
            if isinstance(data, bytes | bytearray) and len(data) == VELODYNE_PACKET_SIZE:
                self._velodyne_packets += 0 if probe else 1
                yield float(stamp), bytes(data)

    def records(self) -> Iterator[Record]:
        """One cloud record per full rotation, in capture order."""
        if self.vendor == "velodyne":
            yield from self._records_velodyne(cast("VelodyneStreamDecoder", self._decoder))
        else:
            yield from self._records_ouster(cast("OusterDecoder", self._decoder))
        if not self._clouds:
            raise LogError(f"{self.path}: {self._why_no_rotation()}", hint=self._no_rotation_hint())

    def _why_no_rotation(self) -> str:
        if self.vendor == "velodyne" and self._velodyne_packets:
            return (
                f"no full Velodyne rotation in the pcap ({self._velodyne_packets} Velodyne data packets "
                f"of {self._packets}): the capture covers less than one turn of the sensor"
            )
        return f"no full {self.vendor.capitalize()} rotation in the pcap ({self._packets} packets)"

    def _no_rotation_hint(self) -> str | None:
        """The Ouster metadata hint only where no Velodyne data packet was seen at all."""
        if self.vendor == "velodyne" and not self._velodyne_packets:
            return "an Ouster pcap needs its metadata: --sensor-metadata FILE.json"
        return None

    def _records_velodyne(self, decoder: VelodyneStreamDecoder) -> Iterator[Record]:
        last = 0
        for stamp, data in self._packets_velodyne():
            last = round(stamp * 1e9)
            for rot in decoder.add(stamp, data):
                yield self._cloud(rot, last)
        for rot in decoder.finish():
            yield self._cloud(rot, last)

    def _records_ouster(self, decoder: OusterDecoder) -> Iterator[Record]:
        import warnings

        from ouster.sdk import core, pcap

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            packets = pcap.PcapPacketSource(str(self.path), sensor_info=[decoder.info])
        try:
            for _, pkt in packets:
                self._packets += 1
                if not isinstance(pkt, core.LidarPacket):
                    continue
                host = int(pkt.host_timestamp)
                for rot in decoder.add(bytes(pkt.buf), host):
                    yield self._cloud(rot, host)
        except RuntimeError as exc:  # the SDK's pcap reader on a damaged file
            raise CorruptLogError(
                f"{self.path}: the pcap breaks after packet {self._packets}: {exc}",
                where=f"packet {self._packets + 1}",
            ) from exc
        finally:
            packets.close()

    def progress(self) -> float | None:
        if self.vendor != "velodyne" or self._file.closed:
            return None
        return min(self._file.tell() / self._size, 1.0)

    def close(self) -> None:
        self._file.close()
