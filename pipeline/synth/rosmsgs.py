"""ROS 2 message definitions (ros2msg text, as ``ros2 bag record`` stores them) and builders for the drive
log."""

from __future__ import annotations

import numpy as np

from pipeline.pointcloud.message import point_fields

_SEP = "=" * 80 + "\n"

_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"


def _join(main: str, *deps: str) -> str:
    return main + "".join(_SEP + d for d in deps)


POINTCLOUD2 = _join(
    "std_msgs/Header header\n"
    "uint32 height\nuint32 width\n"
    "PointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\n"
    "uint8[] data\n"
    "bool is_dense\n",
    _HEADER,
    _TIME,
    "MSG: sensor_msgs/PointField\n"
    "uint8 INT8 = 1\nuint8 UINT8 = 2\nuint8 INT16 = 3\nuint8 UINT16 = 4\n"
    "uint8 INT32 = 5\nuint8 UINT32 = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n"
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n",
)

TFMESSAGE = _join(
    "geometry_msgs/TransformStamped[] transforms\n",
    "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/Transform transform\n",
    _HEADER,
    _TIME,
    "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n",
    _VECTOR3,
    _QUATERNION,
)

IMU = _join(
    "std_msgs/Header header\n"
    "geometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
    "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
    "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
    _HEADER,
    _TIME,
    _QUATERNION,
    _VECTOR3,
)

LOG = _join(
    "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
    "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\nstring function\n"
    "uint32 line\n",
    _TIME,
)

STRING = "string data\n"

# Velodyne driver layout (x, y, z, intensity float32, ring uint16, time float32; packed, 22 bytes)
CLOUD_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 18],
        "itemsize": 22,
    }
)
# ... plus the ground-truth class id
LABELLED_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time", "label"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4", "u1"],
        "offsets": [0, 4, 8, 12, 16, 18, 22],
        "itemsize": 23,
    }
)


def stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def header(ns: int, frame_id: str) -> dict:
    return {"stamp": stamp(ns), "frame_id": frame_id}


def pointcloud2(ns: int, frame_id: str, records: np.ndarray) -> dict:
    """A PointCloud2 message dict for a structured point array (an unorganised cloud, height 1)."""
    dt = records.dtype
    fields = [
        {"name": name, "offset": offset, "datatype": datatype, "count": 1}
        for name, offset, datatype in point_fields(dt)
    ]
    return {
        "header": header(ns, frame_id),
        "height": 1,
        "width": len(records),
        "fields": fields,
        "is_bigendian": False,
        "point_step": int(dt.itemsize),
        "row_step": int(dt.itemsize * len(records)),
        "data": records.tobytes(),
        "is_dense": True,
    }


def quaternion_yaw(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": float(np.sin(yaw / 2)), "w": float(np.cos(yaw / 2))}


def quaternion(r: np.ndarray) -> dict:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i], q[j], q[k] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    q = np.asarray(q) / np.linalg.norm(q)
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def transform(ns: int, parent: str, child: str, matrix: np.ndarray) -> dict:
    """A TransformStamped for a 4x4 pose."""
    t = matrix[:3, 3]
    return {
        "header": header(ns, parent),
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
            "rotation": quaternion(matrix[:3, :3]),
        },
    }


def imu(ns: int, frame_id: str, orientation: np.ndarray, yaw_rate: float, accel: np.ndarray) -> dict:
    cov = [0.0] * 9
    return {
        "header": header(ns, frame_id),
        "orientation": quaternion(orientation),
        "orientation_covariance": [1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4],
        "angular_velocity": {"x": 0.0, "y": 0.0, "z": float(yaw_rate)},
        "angular_velocity_covariance": cov,
        "linear_acceleration": {"x": float(accel[0]), "y": float(accel[1]), "z": float(accel[2])},
        "linear_acceleration_covariance": cov,
    }


def log(ns: int, level: int, name: str, msg: str) -> dict:
    return {
        "stamp": stamp(ns),
        "level": level,
        "name": name,
        "msg": msg,
        "file": "synth_driver.cpp",
        "function": "publish",
        "line": 212,
    }
