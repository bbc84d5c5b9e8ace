"""Tiny nuScenes and SemanticKITTI trees in the exact real on-disk formats, plus what they should convert
to."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

# Independent of harpnext.data.labelsets: the maps of the notes, spelled out for the raw ids the trees use.
NUSCENES_EXPECTED = {
    0: 255,
    2: 6,
    9: 0,
    12: 7,
    14: 1,
    15: 2,
    16: 2,
    17: 3,
    23: 9,
    24: 10,
    26: 12,
    28: 14,
    29: 255,
    30: 15,
    31: 255,
}
KITTI_EXPECTED = {
    0: 255,
    1: 255,
    10: 0,
    11: 1,
    30: 5,
    40: 8,
    44: 9,
    48: 10,
    50: 12,
    52: 255,
    70: 14,
    71: 15,
    72: 16,
    80: 17,
    81: 18,
    99: 255,
    252: 0,
    254: 5,
}

NUSCENES_CATEGORIES = (
    "noise",
    "animal",
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.stroller",
    "human.pedestrian.wheelchair",
    "movable_object.barrier",
    "movable_object.debris",
    "movable_object.pushable_pullable",
    "movable_object.trafficcone",
    "static_object.bicycle_rack",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.car",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.motorcycle",
    "vehicle.trailer",
    "vehicle.truck",
    "flat.driveable_surface",
    "flat.other",
    "flat.sidewalk",
    "flat.terrain",
    "static.manmade",
    "static.other",
    "static.vegetation",
    "vehicle.ego",
)


def rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_z(theta: float) -> list[float]:
    """(w, x, y, z) of a rotation by theta about z."""
    return [math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]


def rigid(rot: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = t
    return m


def _dump(folder: Path, name: str, rows: list[dict]) -> None:
    (folder / f"{name}.json").write_text(json.dumps(rows, indent=0))


def make_nuscenes(
    root: Path,
    scenes: dict[str, int],
    version: str = "v1.0-mini",
    seed: int = 0,
    with_lidarseg: bool = True,
    points_override: dict[tuple[str, int], np.ndarray] | None = None,
) -> dict:
    """Write ``root/<version>/*.json``, ``samples/LIDAR_TOP/*.pcd.bin``, sweeps and
    ``lidarseg/<version>/*.bin``.

    ``scenes`` maps scene name -> number of keyframes. Returns the truth: per (scene, keyframe) the raw
    points (N,5), raw labels, expected pose, timestamp (us) and the file paths.
    """
    rng = np.random.default_rng(seed)
    tables = root / version
    tables.mkdir(parents=True)
    (root / "samples" / "LIDAR_TOP").mkdir(parents=True)
    (root / "sweeps" / "LIDAR_TOP").mkdir(parents=True)
    if with_lidarseg:
        (root / "lidarseg" / version).mkdir(parents=True)
    sensors = [
        {"token": "sensor-lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
        {"token": "sensor-cam", "channel": "CAM_FRONT", "modality": "camera"},
    ]
    lidar_theta, lidar_t = 0.02, [0.94, 0.0, 1.84]
    calib = [
        {
            "token": "cs-lidar",
            "sensor_token": "sensor-lidar",
            "translation": lidar_t,
            "rotation": quat_z(lidar_theta),
            "camera_intrinsic": [],
        },
        {
            "token": "cs-cam",
            "sensor_token": "sensor-cam",
            "translation": [1.7, 0.0, 1.5],
            "rotation": [0.5, -0.5, 0.5, -0.5],
            "camera_intrinsic": [[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1]],
        },
    ]
    scene_rows, sample_rows, sd_rows, ego_rows, seg_rows = [], [], [], [], []
    truth: dict = {"version": version, "frames": {}}
    t_us = 1532402927647951
    raw_ids = np.array(sorted(NUSCENES_EXPECTED), dtype=np.uint8)
    for s_idx, (name, count) in enumerate(scenes.items()):
        tokens = [f"{name}-sample-{k}" for k in range(count)]
        scene_rows.append(
            {
                "token": f"{name}-token",
                "log_token": "log-0",
                "nbr_samples": count,
                "first_sample_token": tokens[0],
                "last_sample_token": tokens[-1],
                "name": name,
                "description": "tiny test scene",
            }
        )
        for k, tok in enumerate(tokens):
            t_us += 500_000
            sample_rows.append(
                {
                    "token": tok,
                    "timestamp": t_us,
                    "prev": tokens[k - 1] if k else "",
                    "next": tokens[k + 1] if k + 1 < count else "",
                    "scene_token": f"{name}-token",
                }
            )
            ego_theta, ego_t = 0.3 * k + s_idx, [100.0 + 5 * k, 200.0 - k, 0.1 * k]
            ego_tok = f"ego-{tok}"
            ego_rows.append(
                {
                    "token": ego_tok,
                    "timestamp": t_us,
                    "rotation": quat_z(ego_theta),
                    "translation": ego_t,
                }
            )
            base = f"n015-2018-07-24-11-22-45+0800__LIDAR_TOP__{t_us}"
            sd_tok = f"sd-{tok}"
            filename = f"samples/LIDAR_TOP/{base}.pcd.bin"
            pts = (points_override or {}).get((name, k))
            if pts is None:
                n = int(rng.integers(40, 90))
                pts = np.zeros((n, 5), dtype=np.float32)
                pts[:, :3] = rng.normal(scale=15.0, size=(n, 3))
                pts[:, 3] = rng.integers(0, 256, n)
                pts[:, 4] = rng.integers(0, 32, n)
            pts.astype("<f4").tofile(root / filename)
            sd_rows.append(
                {
                    "token": sd_tok,
                    "sample_token": tok,
                    "ego_pose_token": ego_tok,
                    "calibrated_sensor_token": "cs-lidar",
                    "timestamp": t_us,
                    "fileformat": "pcd",
                    "is_key_frame": True,
                    "height": 0,
                    "width": 0,
                    "filename": filename,
                    "prev": "",
                    "next": f"sweep-{tok}",
                }
            )
            # a non-keyframe sweep and a camera keyframe, which the converter must leave out
            sweep_file = f"sweeps/LIDAR_TOP/{base}_sweep.pcd.bin"
            rng.normal(size=(10, 5)).astype("<f4").tofile(root / sweep_file)
            ego_rows.append(
                {
                    "token": f"ego-sweep-{tok}",
                    "timestamp": t_us + 50_000,
                    "rotation": [1, 0, 0, 0],
                    "translation": [0, 0, 0],
                }
            )
            sd_rows.append(
                {
                    "token": f"sweep-{tok}",
                    "sample_token": tok,
                    "ego_pose_token": f"ego-sweep-{tok}",
                    "calibrated_sensor_token": "cs-lidar",
                    "timestamp": t_us + 50_000,
                    "fileformat": "pcd",
                    "is_key_frame": False,
                    "height": 0,
                    "width": 0,
                    "filename": sweep_file,
                    "prev": sd_tok,
                    "next": "",
                }
            )
            sd_rows.append(
                {
                    "token": f"cam-{tok}",
                    "sample_token": tok,
                    "ego_pose_token": ego_tok,
                    "calibrated_sensor_token": "cs-cam",
                    "timestamp": t_us,
                    "fileformat": "jpg",
                    "is_key_frame": True,
                    "height": 900,
                    "width": 1600,
                    "filename": f"samples/CAM_FRONT/{base}.jpg",
                    "prev": "",
                    "next": "",
                }
            )
            raw = rng.choice(raw_ids, size=len(pts)).astype(np.uint8)
            seg_file = f"lidarseg/{version}/{sd_tok}_lidarseg.bin"
            if with_lidarseg:
                raw.tofile(root / seg_file)
                seg_rows.append({"token": sd_tok, "sample_data_token": sd_tok, "filename": seg_file})
            pose = rigid(rot_z(ego_theta), ego_t) @ rigid(rot_z(lidar_theta), lidar_t)
            truth["frames"][(name, k)] = {
                "points": pts,
                "raw": raw if with_lidarseg else None,
                "pose": pose,
                "timestamp_us": t_us,
                "points_file": root / filename,
                "labels_file": root / seg_file if with_lidarseg else None,
            }
    _dump(tables, "sensor", sensors)
    _dump(tables, "calibrated_sensor", calib)
    _dump(tables, "scene", scene_rows)
    _dump(tables, "sample", sample_rows)
    _dump(tables, "sample_data", sd_rows)
    _dump(tables, "ego_pose", ego_rows)
    _dump(
        tables,
        "log",
        [
            {
                "token": "log-0",
                "logfile": "n015-2018-07-24-11-22-45+0800",
                "vehicle": "n015",
                "date_captured": "2018-07-24",
                "location": "singapore-onenorth",
            }
        ],
    )
    if with_lidarseg:
        _dump(tables, "lidarseg", seg_rows)
        _dump(
            tables,
            "category",
            [
                {"token": f"cat-{i}", "name": n, "description": "", "index": i}
                for i, n in enumerate(NUSCENES_CATEGORIES)
            ],
        )
    return truth


def make_semantickitti(
    root: Path, sequences: dict[str, int], seed: int = 0, labelled: set[str] | None = None
) -> dict:
    """Write ``root/sequences/NN/{velodyne/*.bin, labels/*.label, poses.txt, calib.txt, times.txt}``.

    Labels are packed as uint32 (instance << 16 | semantic). Returns the truth per (sequence, frame).
    """
    rng = np.random.default_rng(seed)
    raw_ids = np.array(sorted(KITTI_EXPECTED), dtype=np.uint32)
    tr = rigid(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), [-0.004, -0.076, -0.27])
    truth: dict = {"tr": tr, "frames": {}}
    for name, count in sequences.items():
        folder = root / "sequences" / name
        (folder / "velodyne").mkdir(parents=True)
        has_labels = int(name) <= 10 if labelled is None else name in labelled
        if has_labels:
            (folder / "labels").mkdir()
        cam_poses = []
        for k in range(count):
            cam = rigid(
                np.array(
                    [
                        [math.cos(0.1 * k), 0, math.sin(0.1 * k)],
                        [0, 1, 0],
                        [-math.sin(0.1 * k), 0, math.cos(0.1 * k)],
                    ]
                ),
                [0.1 * k, -0.01 * k, 1.2 * k],
            )
            cam_poses.append(cam)
            n = int(rng.integers(30, 70))
            pts = np.empty((n, 4), dtype=np.float32)
            pts[:, :3] = rng.normal(scale=10.0, size=(n, 3))
            pts[:, 3] = rng.random(n)
            pts.astype("<f4").tofile(folder / "velodyne" / f"{k:06d}.bin")
            sem = rng.choice(raw_ids, size=n).astype(np.uint32)
            inst = rng.integers(0, 5, n).astype(np.uint32)
            if has_labels:
                ((inst << 16) | sem).astype("<u4").tofile(folder / "labels" / f"{k:06d}.label")
            truth["frames"][(name, k)] = {
                "points": pts,
                "semantic": sem if has_labels else None,
                "pose": np.linalg.inv(tr) @ cam @ tr,
                "camera_pose": cam,
                "time": 0.1036 * k,
                "points_file": folder / "velodyne" / f"{k:06d}.bin",
                "labels_file": folder / "labels" / f"{k:06d}.label",
            }
        (folder / "poses.txt").write_text(
            "".join(" ".join(f"{v:.12e}" for v in c[:3].reshape(-1)) + "\n" for c in cam_poses)
        )
        (folder / "times.txt").write_text("".join(f"{0.1036 * k:.6e}\n" for k in range(count)))
        p = (
            "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 "
            "7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 "
            "1.000000000000e+00 0.000000000000e+00"
        )
        (folder / "calib.txt").write_text(
            "".join(f"P{i}: {p}\n" for i in range(4))
            + "Tr: "
            + " ".join(f"{v:.12e}" for v in tr[:3].reshape(-1))
            + "\n"
        )
    return truth


def tree_state(root: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime_ns) of every file under root: to prove the input is never modified."""
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*")) if p.is_file()}
