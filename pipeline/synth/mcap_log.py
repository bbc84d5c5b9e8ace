"""Write a simulated drive as a ROS 2 MCAP log, the way a recording on a real car would look.

Topics: ``/lidar/points`` (sensor_msgs/PointCloud2: x, y, z, intensity, ring, time), its ground truth
``/lidar/points/ground_truth`` (the same cloud plus a uint8 ``label``), ``/tf`` (map -> base_link every
scan), ``/tf_static`` (base_link -> lidar), ``/imu/data`` at 100 Hz, ``/rosout`` and ``/driver/status``.
Messages are written in log-time order; a cloud is logged when its revolution has completed.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap_ros2.writer import Writer

from harpnext.atomic import AtomicFile
from pipeline.synth import rosmsgs
from pipeline.synth.drive import LIDAR_OFFSET, Drive, SimScan
from pipeline.synth.sensor import SensorModel

LIDAR_TOPIC = "/lidar/points"
GT_TOPIC = LIDAR_TOPIC + "/ground_truth"
LIDAR_FRAME, BASE_FRAME, MAP_FRAME, IMU_FRAME = "lidar", "base_link", "map", "imu_link"
_LATENCY_NS = 2_000_000


def cloud_records(scan: SimScan, labelled: bool) -> np.ndarray:
    """The scan as a packed structured array in the driver's layout (with ``label`` when ``labelled``)."""
    rec = np.zeros(len(scan.points), dtype=rosmsgs.LABELLED_DTYPE if labelled else rosmsgs.CLOUD_DTYPE)
    rec["x"], rec["y"], rec["z"], rec["intensity"] = scan.points.T
    rec["ring"] = scan.ring
    rec["time"] = scan.time
    if labelled:
        rec["label"] = scan.label
    return rec


class DriveLogWriter:
    """Writes scans to an open binary stream; call ``add`` per scan, then ``finish``."""

    def __init__(self, stream: BinaryIO, sensor: SensorModel, seed: int) -> None:
        self._w = Writer(stream)
        self._sensor = sensor
        self._seed = seed
        self._schemas = {
            "cloud": self._w.register_msgdef("sensor_msgs/msg/PointCloud2", rosmsgs.POINTCLOUD2),
            "tf": self._w.register_msgdef("tf2_msgs/msg/TFMessage", rosmsgs.TFMESSAGE),
            "imu": self._w.register_msgdef("sensor_msgs/msg/Imu", rosmsgs.IMU),
            "log": self._w.register_msgdef("rcl_interfaces/msg/Log", rosmsgs.LOG),
            "str": self._w.register_msgdef("std_msgs/msg/String", rosmsgs.STRING),
        }
        self._pending: list[tuple[int, int, str, str, dict]] = []
        self._order = 0
        self._seq: dict[str, int] = {}
        self._last_scan: SimScan | None = None
        self._rng = np.random.default_rng([seed, 4242])

    def _queue(self, log_ns: int, topic: str, schema: str, message: dict) -> None:
        """Hold a message for ``log_ns``; ties keep the order they were queued in."""
        heapq.heappush(self._pending, (log_ns, self._order, topic, schema, message))
        self._order += 1

    def _flush(self, before_ns: int | None) -> None:
        """Write the held messages logged before ``before_ns`` (all of them for None), in log-time order."""
        while self._pending and (before_ns is None or self._pending[0][0] < before_ns):
            log_ns, _, topic, schema, message = heapq.heappop(self._pending)
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            self._w.write_message(
                topic,
                self._schemas[schema],
                message,
                log_time=log_ns,
                publish_time=log_ns,
                sequence=seq,
            )

    def add(self, scan: SimScan) -> None:
        """Queue everything logged during ``scan``'s revolution and write what is due before the next."""
        t0 = scan.stamp_ns
        period_ns = round(self._sensor.period * 1e9)
        if self._last_scan is None:
            self._queue_start(t0)
        self._queue(
            t0, "/tf", "tf", {"transforms": [rosmsgs.transform(t0, MAP_FRAME, BASE_FRAME, scan.ego_pose)]}
        )
        self._queue_imu(scan, period_ns)
        log_ns = t0 + period_ns + _LATENCY_NS
        for topic, labelled in ((LIDAR_TOPIC, False), (GT_TOPIC, True)):
            self._queue(
                log_ns, topic, "cloud", rosmsgs.pointcloud2(t0, LIDAR_FRAME, cloud_records(scan, labelled))
            )
        if scan.index % 10 == 0:
            status = f"OK rpm={self._sensor.rate_hz * 60:.0f} points={len(scan.points)}"
            self._queue(t0 + 1000, "/driver/status", "str", {"data": status})
        self._last_scan = scan
        self._flush(t0 + period_ns)

    def _queue_start(self, t0: int) -> None:
        """What the log opens with: the static transforms (lidar and IMU on base_link) and a driver line."""
        sensor = self._sensor
        static = np.eye(4)
        static[:3, 3] = (LIDAR_OFFSET[0], 0.0, sensor.mount_height)
        imu_pose = np.eye(4)
        imu_pose[:3, 3] = (0.2, 0.0, 0.5)
        transforms = [
            rosmsgs.transform(t0, BASE_FRAME, LIDAR_FRAME, static),
            rosmsgs.transform(t0, BASE_FRAME, IMU_FRAME, imu_pose),
        ]
        self._queue(t0, "/tf_static", "tf", {"transforms": transforms})
        text = (
            f"{sensor.name}: {sensor.beams} beams, {sensor.columns} columns, {sensor.rate_hz:g} Hz "
            f"(simulated, seed {self._seed})"
        )
        self._queue(t0, "/rosout", "log", rosmsgs.log(t0, 20, "synth_driver", text))

    def _queue_imu(self, scan: SimScan, period_ns: int) -> None:
        """100 Hz IMU over the revolution: gravity plus centripetal acceleration and a little noise."""
        for j in range(10):
            ns = scan.stamp_ns + j * period_ns // 10
            acc = np.array([0.0, scan.speed * scan.yaw_rate, 9.80665]) + self._rng.normal(0, 0.03, 3)
            self._queue(
                ns, "/imu/data", "imu", rosmsgs.imu(ns, IMU_FRAME, scan.ego_pose[:3, :3], scan.yaw_rate, acc)
            )

    def finish(self) -> None:
        """Write what is still held, the drive's metadata record, and close the log."""
        self._flush(None)
        s = self._sensor
        self._w.add_metadata(
            "harpnext.synth",
            {
                "seed": str(self._seed),
                "sensor": s.name,
                "beams": str(s.beams),
                "columns": str(s.columns),
                "rate_hz": f"{s.rate_hz:g}",
                "labelset": "nuscenes16",
                "lidar_topic": LIDAR_TOPIC,
                "ground_truth_topic": GT_TOPIC,
                "ignore_label": "255 (ego vehicle roof)",
            },
        )
        self._w.finish()


def write_drive_mcap(
    path: Path,
    drive: Drive,
    scans: Iterable[SimScan] | None = None,
    on_scan: Callable[[SimScan], None] | None = None,
) -> int:
    """Write ``drive`` (or the given scans of it) to ``path`` atomically; returns the number of scans written.

    The log goes to a temporary file beside ``path``, is fsynced and renamed into place and the folder
    fsynced (``harpnext.atomic``); on any error the temporary file is removed and ``path`` is left as
    it was.
    """
    out = AtomicFile(path)
    n = 0
    try:
        w = DriveLogWriter(out.file, drive.sensor, drive.seed)
        for scan in drive.scans() if scans is None else scans:
            w.add(scan)
            n += 1
            if on_scan is not None:
                on_scan(scan)
        w.finish()
        out.commit()
    except BaseException:
        out.abort()
        raise
    return n
