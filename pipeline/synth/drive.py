"""A simulated drive: the ego follows its lane at 10 Hz and every revolution becomes a labelled scan.

The sensor keeps moving during a revolution, so each column fires from its own position and the cloud is
expressed, point by point, in the sensor frame at firing time, as a real driver without motion compensation
delivers it. Range noise, dropouts and intensities follow :class:`SensorModel` and the surface materials.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.synth.primitives import hit_boxes
from pipeline.synth.raycast import Hits, cast
from pipeline.synth.sensor import SensorModel, get_sensor
from pipeline.synth.world import Street, generate_street

START_TIME_NS = 1_717_243_200_000_000_000  # 2024-06-01 12:00:00 UTC: logs start at a fixed, plausible time
LIDAR_OFFSET = np.array([0.95, 0.0, 0.0])  # sensor ahead of base_link (rear axle); height from the sensor
# The ego car's roof around the sensor (2.2 x 1.2 m, 0.4 m below it; windscreen and rear window fall away
# beyond): its returns are real points, which nuScenes labels vehicle.ego, i.e. ignore (255) in the 16
# classes.
EGO_LENGTH, EGO_WIDTH, EGO_ROOF_DROP, EGO_CENTER_X = 2.2, 1.2, 0.4, 0.0
IGNORE = 255


def add_ego_body(hits: Hits, sensor: SensorModel, refl: float = 0.2) -> Hits:
    """Let the rays that hit the ego car's own roof return from it, labelled 255 (ignore)."""
    down = np.flatnonzero(sensor.directions[:, 2] < -0.05)
    d = sensor.directions[down]
    roof = sensor.mount_height - EGO_ROOF_DROP

    def rep(v: object) -> np.ndarray:
        return np.broadcast_to(np.asarray(v, np.float64), (len(d), 3))

    t, n = hit_boxes(
        np.zeros((len(d), 3)),
        d,
        rep([EGO_CENTER_X, 0.0, roof / 2 - sensor.mount_height]),
        rep([EGO_LENGTH / 2, EGO_WIDTH / 2, roof / 2]),
        np.zeros(len(d)),
    )
    closer = t < hits.t[down]
    idx = down[closer]
    out = Hits(
        t=hits.t.copy(),
        label=hits.label.copy(),
        refl=hits.refl.copy(),
        cos=hits.cos.copy(),
        jitter=hits.jitter.copy(),
    )
    out.t[idx] = t[closer]
    out.label[idx] = IGNORE
    out.refl[idx] = refl
    out.cos[idx] = np.abs(np.einsum("ij,ij->i", n[closer], d[closer]))
    out.jitter[idx] = 0.0
    return out


def measure(
    hits: Hits, sensor: SensorModel, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the sensor reports of ``hits``: the measured range and intensity (0..255) of every ray, and which
    rays return (in range and not dropped; weak and far returns drop out more often)."""
    n = len(hits.t)
    noise = rng.standard_normal((3, n)).astype(np.float32)
    ring = sensor.ring_index
    r = hits.t + sensor.ring_bias[ring] + sensor.range_sigma * noise[0] + hits.jitter * np.abs(noise[1])
    # intensity: material reflectivity, Lambertian-ish incidence falloff, per-laser gain, a little speckle
    inten = 204.0 * hits.refl * (0.3 + 0.7 * hits.cos) * sensor.ring_gain[ring] * (1.0 + 0.08 * noise[2])
    inten = np.clip(np.rint(inten + rng.normal(0.0, 0.8, n)), 0, 255).astype(np.float32)
    finite = np.isfinite(r)
    r_safe = np.where(finite, r, sensor.max_range)
    far = r_safe / sensor.max_range
    p_drop = sensor.dropout + 0.5 * np.exp(-inten / 2.0) * np.sqrt(far) + 0.5 * far**4
    keep = finite & (r > sensor.min_range) & (r < sensor.max_range) & (rng.random(n) >= p_drop)
    return r, inten, keep


@dataclass(frozen=True)
class SimScan:
    """One revolution: points in the sensor frame in firing order (column-major, ring 0 first)."""

    index: int
    stamp_ns: int  # start of the revolution
    points: np.ndarray  # (N, 4) float32 x, y, z, intensity 0..255
    ring: np.ndarray  # (N,) uint16
    time: np.ndarray  # (N,) float32 seconds since stamp
    label: np.ndarray  # (N,) uint8 nuScenes-16 class id
    ego_pose: np.ndarray  # (4, 4) base_link -> map at stamp
    sensor_pose: np.ndarray  # (4, 4) lidar -> map at stamp
    speed: float  # ego speed, m/s
    yaw_rate: float  # rad/s


def rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), the ROS convention for vehicle attitude."""
    cy, sy, cp, sp, cr, sr = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def pose_matrix(
    x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
) -> np.ndarray:
    """The 4x4 pose at (x, y, z) with the attitude of :func:`rotation`."""
    m = np.eye(4)
    m[:3, :3] = rotation(yaw, pitch, roll)
    m[:3, 3] = (x, y, z)
    return m


class Drive:
    """A street plus the ego trajectory through it; ``scans()`` yields the revolutions in order."""

    def __init__(self, seed: int = 0, scans: int = 50, sensor: SensorModel | str = "hdl32"):
        self.seed = int(seed)
        self.n_scans = int(scans)
        self.sensor = get_sensor(sensor) if isinstance(sensor, str) else sensor
        rng = np.random.default_rng([self.seed, 11])
        speed = float(rng.uniform(2.5, 12.0))  # 9 to 43 km/h: city traffic
        length = speed * self.n_scans * self.sensor.period + 5.0
        self.street: Street = generate_street(self.seed, length, ego_speed=speed)
        self.speed = speed
        self._wobble_amp = float(rng.uniform(0.05, 0.25))
        self._wobble_period = float(rng.uniform(6.0, 14.0))
        self._wobble_phase = float(rng.uniform(0, 2 * np.pi))
        # body pitch and roll: the suspension rocks a few tenths of a degree
        att = np.random.default_rng([self.seed, 12])
        self._ego_refl = float(att.uniform(0.1, 0.35))
        self._att_amp = np.radians(att.uniform([0.1, 0.08], [0.4, 0.3]))
        self._att_w = 2 * np.pi / att.uniform([1.5, 2.0], [4.0, 5.0])
        self._att_phase = att.uniform(0, 2 * np.pi, 2)

    def ego_state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ego x, y, yaw at times ``t`` (seconds since the drive started): lane keeping with a slow weave."""
        t = np.asarray(t, dtype=np.float64)
        w = 2 * np.pi / self._wobble_period
        x = self.speed * t
        y = self.street.ego_y + self._wobble_amp * np.sin(w * t + self._wobble_phase)
        yaw = np.arctan2(self._wobble_amp * w * np.cos(w * t + self._wobble_phase), self.speed)
        return x, y, yaw

    def attitude(self, t: float) -> tuple[float, float]:
        """Body pitch and roll (radians) at time ``t``."""
        a = self._att_amp * np.sin(self._att_w * t + self._att_phase)
        return float(a[0]), float(a[1])

    def scan(self, k: int) -> SimScan:
        """Simulate revolution ``k`` (deterministic in seed and k)."""
        sensor = self.sensor
        rng = np.random.default_rng([self.seed, k, 99])
        t0 = k * sensor.period
        t_mid = t0 + sensor.period / 2
        pitch, roll = self.attitude(t_mid)
        yaw_mid = float(self.ego_state(t_mid)[2])
        hits = cast(
            self.street,
            sensor,
            self._origins(t0 + np.arange(sensor.columns) / sensor.columns * sensor.period, pitch, roll),
            yaw_mid,
            t_mid,
            salt=self.seed * 1_000_003 + k,
            rotation=rotation(yaw_mid, pitch, roll),
        )
        hits = add_ego_body(hits, sensor, refl=self._ego_refl)
        r, inten, keep = measure(hits, sensor, rng)
        # firing order: column by column, ring 0 first
        order = np.arange(len(r)).reshape(sensor.beams, sensor.columns).T.ravel()
        idx = order[keep[order]]
        pts = sensor.directions[idx] * r[idx, None]
        x0, y0, yaw0 = (float(v) for v in self.ego_state(t0))
        ego = pose_matrix(x0, y0, 0.0, yaw0, pitch, roll)
        yaw_rate = float(np.gradient(self.ego_state(np.array([t0 - 0.01, t0, t0 + 0.01]))[2], 0.01)[1])
        return SimScan(
            index=k,
            stamp_ns=START_TIME_NS + round(t0 * 1e9),
            points=np.concatenate([pts, inten[idx, None]], 1).astype(np.float32),
            ring=sensor.ring_index[idx],
            time=sensor.column_time[idx],
            label=hits.label[idx],
            ego_pose=ego,
            sensor_pose=ego @ pose_matrix(LIDAR_OFFSET[0], 0.0, sensor.mount_height, 0.0),
            speed=self.speed,
            yaw_rate=yaw_rate,
        )

    def _origins(self, col_t: np.ndarray, pitch: float, roll: float) -> np.ndarray:
        """The sensor position of every ray (R, 3): each column fires from where the ego is at ``col_t``,
        the mount tilted by the body's pitch and roll."""
        sensor = self.sensor
        ex, ey, eyaw = self.ego_state(col_t)
        mount = np.array([LIDAR_OFFSET[0], 0.0, sensor.mount_height])
        tilt = rotation(0.0, pitch, roll) @ mount
        c, s = np.cos(eyaw), np.sin(eyaw)
        origins_col = np.stack(
            [
                ex + c * tilt[0] - s * tilt[1],
                ey + s * tilt[0] + c * tilt[1],
                np.full_like(ex, tilt[2]),
            ],
            1,
        )
        return np.tile(origins_col, (sensor.beams, 1))

    def scans(self) -> Iterator[SimScan]:
        """Every revolution of the drive, in order."""
        for k in range(self.n_scans):
            yield self.scan(k)
