"""Packet logs for the packet tests, written with the real writers (mcap_ros2, rosbags, dpkt).

The packets themselves come from the real samples in ../shared (a VLP-16 ROS 2 bag, an OS-2-32
pcap); these helpers only re-wrap them in other containers, as a user's recorder would.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VELODYNE_SAMPLE = "velodyne-vlp16/1673400471837873222"
VELODYNE_TRUTH = "velodyne-vlp16/1673400472138016708.pcd"
VELODYNE_TRUTH_LOG_TIME = 1673400472138016708
OUSTER_SAMPLE = "ouster-os2-32/OS-2-32-U0_v2.0.0_1024x10"

VELODYNE_PACKET_ROS2 = "builtin_interfaces/Time stamp\nuint8[1206] data\n"
VELODYNE_SCAN_ROS2 = "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n"
VELODYNE_PACKET_ROS1 = "time stamp\nuint8[1206] data\n"
VELODYNE_SCAN_ROS1 = "Header header\nvelodyne_msgs/VelodynePacket[] packets\n"
OUSTER_PACKET = "uint8[] buf\n"


def read_pcd(path: Path) -> np.ndarray:
    """(N, 3) float64 x, y, z of a binary PCD (the fields and sizes its header declares)."""
    raw = path.read_bytes()
    end = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    header = dict(
        line.split(" ", 1) for line in raw[:end].decode().splitlines() if line and not line.startswith("#")
    )
    names, sizes, types = header["FIELDS"].split(), header["SIZE"].split(), header["TYPE"].split()
    kinds = {"F": "f", "U": "u", "I": "i"}
    dt = np.dtype([(n, f"<{kinds[t]}{s}") for n, s, t in zip(names, sizes, types, strict=True)])
    pts = np.frombuffer(raw[end:], dt, count=int(header["POINTS"]))
    return np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)


def velodyne_scans(shared: Path) -> list[tuple[int, bytes]]:
    """(log time, CDR bytes) of the sample bag's VelodyneScan messages, read with rosbags."""
    from rosbags.rosbag2 import Reader

    with Reader(shared / "samples" / VELODYNE_SAMPLE) as r:
        return [(int(t), bytes(raw)) for _, t, raw in r.messages()]


def _typestore(ros1: bool):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    pkt, scan = (
        (VELODYNE_PACKET_ROS1, VELODYNE_SCAN_ROS1) if ros1 else (VELODYNE_PACKET_ROS2, VELODYNE_SCAN_ROS2)
    )
    types.update(get_types_from_msg(pkt, "velodyne_msgs/msg/VelodynePacket"))
    types.update(get_types_from_msg(scan, "velodyne_msgs/msg/VelodyneScan"))
    types.update(get_types_from_msg(OUSTER_PACKET, "ouster_ros/msg/PacketMsg"))
    types.update(get_types_from_msg(OUSTER_PACKET, "ouster_sensor_msgs/msg/PacketMsg"))
    ts.register(types)
    return ts


def write_velodyne_mcap(path: Path, scans: list[tuple[int, bytes]], chatter: bool = True) -> None:
    """A ROS 2 MCAP (mcap_ros2 writer, ros2msg schema) with the scans on /velodyne_packets."""
    from mcap_ros2.writer import Writer

    ts = _typestore(False)
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(
            "velodyne_msgs/msg/VelodyneScan",
            VELODYNE_SCAN_ROS2
            + "=" * 80
            + "\nMSG: velodyne_msgs/VelodynePacket\n"
            + VELODYNE_PACKET_ROS2
            + "=" * 80
            + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
        )
        strings = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for i, (t, raw) in enumerate(scans):
            msg = ts.deserialize_cdr(raw, "velodyne_msgs/msg/VelodyneScan")
            w.write_message(
                "/velodyne_packets", schema, _as_dict(msg), log_time=t, publish_time=t, sequence=i
            )
            if chatter:
                w.write_message("/chatter", strings, {"data": f"hi {i}"}, log_time=t + 1, publish_time=t + 1)
        w.finish()


def _as_dict(msg) -> dict:
    return {
        "header": {
            "stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec},
            "frame_id": msg.header.frame_id,
        },
        "packets": [
            {"stamp": {"sec": p.stamp.sec, "nanosec": p.stamp.nanosec}, "data": bytes(p.data)}
            for p in msg.packets
        ],
    }


def write_velodyne_ros1_bag(path: Path, scans: list[tuple[int, bytes]]) -> None:
    """A ROS 1 bag (rosbags writer) with the scans re-serialised as velodyne_msgs/VelodyneScan."""
    from rosbags.rosbag1 import Writer

    ts2, ts1 = _typestore(False), _typestore(True)
    with Writer(path) as w:
        conn = w.add_connection("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", typestore=ts1)
        for i, (t, raw) in enumerate(scans):
            m = ts2.deserialize_cdr(raw, "velodyne_msgs/msg/VelodyneScan")
            T = ts1.types
            hdr = T["std_msgs/msg/Header"](seq=i, stamp=m.header.stamp, frame_id=m.header.frame_id)
            msg = T["velodyne_msgs/msg/VelodyneScan"](header=hdr, packets=m.packets)
            w.write(conn, t, ts1.serialize_ros1(msg, "velodyne_msgs/msg/VelodyneScan"))


def velodyne_pcap(path: Path, scans: list[tuple[int, bytes]]) -> int:
    """A pcap (dpkt writer, Ethernet/IPv4/UDP to port 2368) of the scans' packets; returns the count."""
    import dpkt

    ts = _typestore(False)
    n = 0
    with open(path, "wb") as f:
        w = dpkt.pcap.Writer(f)
        for _, raw in scans:
            for p in ts.deserialize_cdr(raw, "velodyne_msgs/msg/VelodyneScan").packets:
                udp = dpkt.udp.UDP(sport=2368, dport=2368, data=bytes(p.data))
                udp.ulen = len(udp)
                ip = dpkt.ip.IP(src=b"\xc0\xa8\x01\xc9", dst=b"\xff\xff\xff\xff", p=17, data=udp)
                ip.len = len(ip)
                eth = dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=ip)
                w.writepkt(bytes(eth), ts=p.stamp.sec + p.stamp.nanosec * 1e-9)
                n += 1
    return n


def ouster_packets(shared: Path) -> list[tuple[int, bytes]]:
    """(host time ns, bytes) of the OS-2-32 pcap's lidar packets, read with ouster-sdk."""
    import warnings

    from ouster.sdk import core, pcap

    base = shared / "samples" / OUSTER_SAMPLE
    info = core.SensorInfo((base.parent / (base.name + ".json")).read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src = pcap.PcapPacketSource(str(base.parent / (base.name + ".pcap")), sensor_info=[info])
        out = [(int(p.host_timestamp), bytes(p.buf)) for _, p in src if isinstance(p, core.LidarPacket)]
    src.close()
    return out


def write_ouster_bag(
    path: Path,
    packets: list[tuple[int, bytes]],
    metadata: str | None,
    *,
    ros1: bool,
    metadata_first: bool = True,
) -> None:
    """Ouster packets as a ROS 1 bag (ouster_ros/PacketMsg) or a ROS 2 bag (ouster_sensor_msgs),
    with the metadata JSON on /os_node/metadata (std_msgs/String) like ouster-ros records it."""
    ts = _typestore(ros1)
    ptype = "ouster_ros/msg/PacketMsg" if ros1 else "ouster_sensor_msgs/msg/PacketMsg"
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path)
    with writer as w:
        conn = w.add_connection("/os_node/lidar_packets", ptype, typestore=ts)
        meta_conn = w.add_connection("/os_node/metadata", "std_msgs/msg/String", typestore=ts)
        imu = w.add_connection("/os_node/imu_packets", ptype, typestore=ts)
        t_meta = packets[0][0] - 1 if metadata_first else packets[-1][0] + 1
        items = [(t, "pkt", data) for t, data in packets] + [(packets[0][0], "imu", bytes(48))]
        if metadata is not None:
            items.append((t_meta, "meta", metadata))
        for t, kind, data in sorted(items, key=lambda x: x[0]):
            if kind == "meta":
                w.write(meta_conn, t, ser(ts.types["std_msgs/msg/String"](data=data), "std_msgs/msg/String"))
            else:
                msg = ts.types[ptype](buf=np.frombuffer(data, dtype=np.uint8))
                w.write(conn if kind == "pkt" else imu, t, ser(msg, ptype))


def synthetic_ouster(frames: int = 2, seed: int = 0, partial: int = 10):
    """Ouster packets made by ouster-sdk itself (``frame_to_packets``) from frames of known ranges.

    An OS-1-64 in 1024x10 mode with the SDK's default beam geometry, described by metadata JSON in
    the sensor's own (firmware 2.0) layout; ``frames`` full frames of random ranges (a fifth of the
    pixels without return), then ``partial`` packets of one more frame. Returns (metadata JSON,
    [(host time ns, packet bytes)], [expected destaggered xyz (H, W, 3) with NaN, per full frame]).
    Needs no ../shared.
    """
    import json
    import warnings

    from ouster.sdk import core

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = core.SensorInfo.from_default(core.LidarMode._1024x10)
        meta = {
            "prod_line": "OS-1-64",
            "build_rev": "v2.0.0",
            "lidar_mode": "1024x10",
            "prod_sn": "992000000001",
            "beam_altitude_angles": [float(a) for a in d.beam_altitude_angles],
            "beam_azimuth_angles": [float(a) for a in d.beam_azimuth_angles],
            "lidar_origin_to_beam_origin_mm": float(d.lidar_origin_to_beam_origin_mm),
            "lidar_to_sensor_transform": [float(x) for x in np.asarray(d.lidar_to_sensor_transform).ravel()],
            "imu_to_sensor_transform": [float(x) for x in np.asarray(d.imu_to_sensor_transform).ravel()],
            "data_format": {
                "pixels_per_column": 64,
                "columns_per_packet": 16,
                "columns_per_frame": 1024,
                "pixel_shift_by_row": [int(x) for x in d.format.pixel_shift_by_row],
                "column_window": [0, 1023],
            },
        }
        text = json.dumps(meta)
        info = core.SensorInfo(text)
        fmt = core.PacketFormat(info)
        lut = core.XYZLut(info)
        rng = np.random.default_rng(seed)
        packets, expected = [], []
        t0 = 1_700_000_000_000_000_000
        for f in range(frames + (1 if partial else 0)):
            fr = core.LidarFrame(info)
            r = rng.integers(500, 60_000, (fr.h, fr.w)).astype(np.uint32)
            r[rng.random((fr.h, fr.w)) < 0.2] = 0
            fr.field("RANGE")[:] = r
            fr.field("REFLECTIVITY")[:] = rng.integers(0, 256, (fr.h, fr.w))
            start = t0 + f * 100_000_000
            fr.timestamp[:] = start + np.arange(fr.w, dtype=np.uint64) * 97_656
            fr.measurement_id[:] = np.arange(fr.w)
            fr.status[:] = 0xFFFFFFFF
            fr.frame_id = 100 + f
            pk = core.frame_to_packets(fr, fmt, info.init_id, info.sn)
            if f == frames:
                pk = pk[:partial]
            else:
                xyz = lut(fr)
                xyz[r == 0] = np.nan
                expected.append(np.stack([core.destagger(info, xyz[..., i]) for i in range(3)], -1))
            packets += [(start + 1_000_000 * i, bytes(p.buf)) for i, p in enumerate(pk)]
    return text, packets, expected


VLP16_ELEVATION_DEG = (-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15)


def vlp16_packet(azimuth_deg: float, distance_m: float, t_us: int, product_id: int = 0x22) -> bytes:
    """One VLP-16 data packet (strongest return) laid out as the VLP-16 manual specifies: 12 blocks of
    0xFFEE, azimuth (0.01 deg) and 2 x 16 (distance in 2 mm, reflectivity), then the timestamp (us
    past the hour), return mode 0x37 and product id 0x22. Every return at ``distance_m``; test data
    for the decoder, which is velodyne-decoder's. Another ``product_id`` (0x21 HDL-32E, 0x28 VLP-32C)
    labels the same 32-channel blocks as that model; their channels 16-31 are other lasers than 0-15,
    so they return at ``distance_m`` + 3 m (a VLP-16 block fires its 16 lasers twice: equal ranges)."""
    out = bytearray()
    for b in range(12):
        az = round((azimuth_deg + b * 0.4) * 100) % 36000
        out += b"\xff\xee" + az.to_bytes(2, "little")
        for k in range(32):
            far = 3.0 if product_id != 0x22 and k >= 16 else 0.0
            dist = round((distance_m + far) / 0.002)
            out += dist.to_bytes(2, "little") + bytes([(k * 7) % 256])
    out += (t_us % 3_600_000_000).to_bytes(4, "little") + bytes([0x37, product_id])
    assert len(out) == 1206
    return bytes(out)


def vlp16_scans(
    rotations: int = 2, distance_m: float = 10.0, start_s: float = 1_700_000_000.0, product_id: int = 0x22
):
    """VelodyneScan messages as (log time ns, CDR bytes): one rotation each, 75 packets of 4.8 deg."""
    ts = _typestore(False)
    T = ts.types
    out = []
    for r in range(rotations):
        packets = []
        for p in range(75):
            t = start_s + r * 0.1 + p * 0.1 / 75
            pkt = vlp16_packet(p * 4.8, distance_m, int(t * 1e6), product_id)
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t % 1) * 1e9))
            packets.append(
                T["velodyne_msgs/msg/VelodynePacket"](stamp=stamp, data=np.frombuffer(pkt, np.uint8))
            )
        hdr = T["std_msgs/msg/Header"](stamp=packets[-1].stamp, frame_id="velodyne")
        msg = T["velodyne_msgs/msg/VelodyneScan"](header=hdr, packets=packets)
        log_time = round((start_s + (r + 1) * 0.1) * 1e9)
        out.append((log_time, bytes(ts.serialize_cdr(msg, "velodyne_msgs/msg/VelodyneScan"))))
    return out


def vls128_scan(packets: int = 600, start_s: float = 1_700_000_000.0) -> list[tuple[int, bytes]]:
    """One VelodyneScan of VLS-128 packets (product id 0xA1): 12 blocks cycling through the four
    32-laser banks (flags 0xFFEE, 0xFFDD, 0xFFCC, 0xFFBB), every return at 5000 distance units."""
    ts = _typestore(False)
    T = ts.types
    pkts = []
    for p in range(packets):
        out = bytearray()
        for b in range(12):
            az = round((p * 0.6 + (b // 4) * 0.2) * 100) % 36000
            out += bytes([0xFF, (0xEE, 0xDD, 0xCC, 0xBB)[b % 4]]) + az.to_bytes(2, "little")
            for k in range(32):
                out += (5000).to_bytes(2, "little") + bytes([k])
        t = start_s + p * 1e-4
        out += int(t * 1e6 % 3_600_000_000).to_bytes(4, "little") + bytes([0x37, 0xA1])
        stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t % 1) * 1e9))
        pkts.append(
            T["velodyne_msgs/msg/VelodynePacket"](stamp=stamp, data=np.frombuffer(bytes(out), np.uint8))
        )
    hdr = T["std_msgs/msg/Header"](stamp=pkts[-1].stamp, frame_id="velodyne")
    msg = T["velodyne_msgs/msg/VelodyneScan"](header=hdr, packets=pkts)
    return [(round((start_s + 0.1) * 1e9), bytes(ts.serialize_cdr(msg, "velodyne_msgs/msg/VelodyneScan")))]


def within(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """Whether each row of ``a`` has a row of ``b`` within ``radius`` metres (both (N, 3)).

    Cells twice the radius wide: a ball of the radius meets at most two cells along each axis (the
    point's own and the neighbour on the side it lies nearer), so eight cell look-ups a point, each
    a ``searchsorted`` into ``b``'s sorted cells, the candidates of all points compared at once.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros(len(a), bool)
    size = 2 * radius
    cells_a = np.floor(a / size).astype(np.int64)
    side = np.where(a / size - cells_a < 0.5, -1, 1)
    cells_b = np.floor(b / size).astype(np.int64)
    lo = np.minimum(cells_a.min(0), cells_b.min(0)) - 1
    span = np.maximum(cells_a.max(0), cells_b.max(0)) - lo + 2

    def key(c: np.ndarray) -> np.ndarray:
        c = c - lo
        return (c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2]

    order = np.argsort(key(cells_b), kind="stable")
    pts = b[order]
    cells, first, per_cell = np.unique(key(cells_b)[order], return_index=True, return_counts=True)
    found = np.zeros(len(a), bool)
    for use in np.stack(np.meshgrid(*[[0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3):
        todo = np.flatnonzero(~found)
        k = key(cells_a[todo] + side[todo] * use)
        at = np.minimum(np.searchsorted(cells, k), len(cells) - 1)
        count = np.where(cells[at] == k, per_cell[at], 0)
        owner = np.repeat(np.arange(len(todo)), count)
        cand = (
            np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + np.repeat(first[at], count)
        )
        hit = np.linalg.norm(pts[cand] - a[todo[owner]], axis=1) <= radius
        found[todo[owner[hit]]] = True
    return found


def with_factory_byte(scans: list[tuple[int, bytes]], byte: int) -> list[tuple[int, bytes]]:
    """The VelodyneScan messages with every packet's factory byte (offset 1205) set to ``byte``: e.g.
    0x21 makes the VLP-16 sample's packets look like those of older VLP-16 firmware (HDL-32E byte)."""
    ts = _typestore(False)
    out = []
    for t, raw in scans:
        msg = ts.deserialize_cdr(raw, "velodyne_msgs/msg/VelodyneScan")
        for p in msg.packets:
            p.data = p.data.copy()
            p.data[1205] = byte
        out.append((t, bytes(ts.serialize_cdr(msg, "velodyne_msgs/msg/VelodyneScan"))))
    return out
