"""nuScenes (lidarseg) -> harpnext dataset: keyframe LIDAR_TOP sweeps of each scene, labels mapped to 16
classes.

Reads the real layout without nuscenes-devkit:
``ROOT/<version>/{scene,sample,sample_data,calibrated_sensor,ego_pose,sensor,lidarseg,category}.json``,
``ROOT/samples/LIDAR_TOP/*.pcd.bin`` (float32 x, y, z, intensity, ring) and
``ROOT/lidarseg/<version>/<token>_lidarseg.bin`` (uint8 category index per point).
The big tables (sample_data, ego_pose: millions of rows in v1.0-trainval) are streamed and filtered to
the LIDAR_TOP keyframes. Pose of a scan = ego_pose ∘ calibrated_sensor (LiDAR -> world).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from pipeline.convert.common import (
    BadScan,
    Frame,
    LoadedScan,
    SequenceJob,
    iter_json_array,
    read_float_records,
    read_int_records,
    warn,
)

LABELSET = "nuscenes16"
FRAME_ID = "LIDAR_TOP"
CHANNEL = "LIDAR_TOP"

# Category index -> name of the nuScenes lidarseg release; the nuscenes16 raw ids use these indices.
# category.json of a root is matched against it by name, so a root with other indices still maps right.
CATEGORY_NAMES = (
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

# Which official scene lists give the splits of each version (output split name -> list name).
VERSION_SPLITS = {
    "v1.0-mini": {"train": "mini_train", "val": "mini_val"},
    "v1.0-trainval": {"train": "train", "val": "val"},
    "v1.0-test": {"test": "test"},
}


@functools.lru_cache(maxsize=1)
def official_splits() -> dict[str, list[str]]:
    """The official nuScenes scene-name lists (train 700, val 150, test 150, mini_train 8, mini_val 2)."""
    text = resources.files("pipeline.convert").joinpath("nuscenes_splits.json").read_text()
    return {k: v for k, v in json.loads(text).items() if isinstance(v, list)}


def quaternion_matrix(wxyz) -> np.ndarray:
    """3x3 rotation of a unit quaternion given as (w, x, y, z), nuScenes' order."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform(translation, rotation_wxyz) -> np.ndarray:
    """4x4 rigid transform from a nuScenes translation + rotation record."""
    t = np.eye(4)
    t[:3, :3] = quaternion_matrix(rotation_wxyz)
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


def find_version(root: Path, version: str | None) -> str:
    """The table folder to use: ``version`` if given, else the only ``v1.0-*`` folder under root."""
    if not root.is_dir():
        raise InputError(f"nuScenes root {root} is not a folder")
    found = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name.startswith("v1.0-"))
    if version is not None:
        if not (root / version).is_dir():
            raise InputError(f"{root}: no {version}/ table folder (found: {', '.join(found) or 'none'})")
        return version
    if not found:
        raise InputError(f"{root}: no v1.0-*/ table folder; not a nuScenes root")
    if len(found) > 1:
        raise InputError(f"{root}: several table folders ({', '.join(found)}); choose one with --version")
    return found[0]


def _table(folder: Path, name: str, required: bool = True) -> Path | None:
    path = folder / f"{name}.json"
    if not path.is_file():
        if required:
            raise InputError(f"{path} is missing; not a complete nuScenes table folder")
        return None
    return path


def _rows(path: Path):
    try:
        yield from iter_json_array(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None


def _field(row: dict, key: str, path: Path):
    try:
        return row[key]
    except KeyError:
        raise InputError(f"{path}: a row lacks the '{key}' field") from None


def category_table(category_path: Path | None) -> np.ndarray:
    """uint8 table: category index in this root's lidarseg files -> nuscenes16 class (255 = ignore)."""
    labelset = get_labelset(LABELSET)
    standard = labelset.lookup_table(256)
    if category_path is None:
        return standard
    by_name = {n: i for i, n in enumerate(CATEGORY_NAMES)}
    table = np.full(256, labelset.ignore_index, dtype=np.uint8)
    rows = list(_rows(category_path))
    if not any("index" in r for r in rows):  # tables older than lidarseg: indices are the standard ones
        return standard
    for r in rows:
        if "index" not in r:
            continue
        index, name = int(r["index"]), str(_field(r, "name", category_path))
        if name not in by_name:
            warn(f"{category_path}: unknown category {name!r} (index {index}) is ignored")
            continue
        if 0 <= index < 256:
            table[index] = standard[by_name[name]]
    return table


@dataclass
class Plan:
    version: str
    jobs: list[SequenceJob]
    has_labels: bool
    label_table: np.ndarray
    split_source: str


def plan(root: Path, version: str | None = None, scenes: list[str] | None = None) -> Plan:
    """Join the tables into one job per scene: its keyframes in order with files, timestamps and poses."""
    root = Path(root)
    version = find_version(root, version)
    folder = root / version
    sensor_p, cs_p, sd_p, ego_p, scene_p, sample_p = (
        _table(folder, n)
        for n in ("sensor", "calibrated_sensor", "sample_data", "ego_pose", "scene", "sample")
    )
    lidarseg_p = _table(folder, "lidarseg", required=False)
    category_p = _table(folder, "category", required=False)

    lidar_sensors = {_field(r, "token", sensor_p) for r in _rows(sensor_p) if r.get("channel") == CHANNEL}
    if not lidar_sensors:
        raise InputError(f"{sensor_p}: no {CHANNEL} sensor")
    calib = {
        r["token"]: transform(_field(r, "translation", cs_p), _field(r, "rotation", cs_p))
        for r in _rows(cs_p)
        if r.get("sensor_token") in lidar_sensors
    }
    keyframes: dict[str, dict] = {}  # sample token -> its LIDAR_TOP keyframe sample_data row
    for r in _rows(sd_p):  # streamed: millions of rows in trainval, a few thousand kept
        if r.get("calibrated_sensor_token") in calib and r.get("is_key_frame", False):
            keyframes[_field(r, "sample_token", sd_p)] = {
                k: _field(r, k, sd_p)
                for k in (
                    "token",
                    "ego_pose_token",
                    "calibrated_sensor_token",
                    "timestamp",
                    "filename",
                )
            }
    needed = {r["ego_pose_token"] for r in keyframes.values()}
    ego = {
        r["token"]: transform(_field(r, "translation", ego_p), _field(r, "rotation", ego_p))
        for r in _rows(ego_p)
        if r.get("token") in needed
    }
    samples = {_field(r, "token", sample_p): r for r in _rows(sample_p)}
    lidarseg = {}
    if lidarseg_p is not None:
        lidarseg = {
            _field(r, "sample_data_token", lidarseg_p): _field(r, "filename", lidarseg_p)
            for r in _rows(lidarseg_p)
        }
    has_labels = bool(lidarseg)
    if not has_labels:
        warn(f"{folder}: no lidarseg annotations; scans are converted without labels")

    scene_rows = sorted(_rows(scene_p), key=lambda r: str(_field(r, "name", scene_p)))
    names = [r["name"] for r in scene_rows]
    if scenes is not None:
        unknown = sorted(set(scenes) - set(names))
        if unknown:
            raise InputError(f"--scenes: no scene {', '.join(unknown)} in {folder}")
        scene_rows = [r for r in scene_rows if r["name"] in set(scenes)]

    lists = official_splits()
    split_of = {
        name: split
        for split, list_name in VERSION_SPLITS.get(version, {}).items()
        for name in lists[list_name]
    }
    split_source = f"official nuScenes scene lists of {version}" if version in VERSION_SPLITS else ""
    if not split_source:  # an unknown version: use every official list
        for split in ("train", "val", "test"):
            split_of.update(dict.fromkeys(lists[split], split))
        split_source = "official nuScenes train/val/test scene lists"
    jobs = []
    for scene in scene_rows:
        name = scene["name"]
        split = split_of.get(name)
        if split is None:
            warn(f"scene {name} is in no official {version} split list; it goes to split 'other'")
            split = "other"
        frames: list[Frame] = []
        skipped: list[tuple[int, str]] = []
        token = _field(scene, "first_sample_token", scene_p)
        index = 0
        seen = set()
        while token:
            if token in seen or token not in samples:
                raise InputError(f"{sample_p}: broken sample chain in scene {name} at {token!r}")
            seen.add(token)
            sd = keyframes.get(token)
            if sd is None:
                skipped.append((index, f"sample {token} has no {CHANNEL} keyframe in sample_data"))
            elif sd["ego_pose_token"] not in ego:
                skipped.append((index, f"sample_data {sd['token']}: ego_pose {sd['ego_pose_token']} missing"))
            else:
                pose = ego[sd["ego_pose_token"]] @ calib[sd["calibrated_sensor_token"]]
                label_file = lidarseg.get(sd["token"])
                if has_labels and label_file is None:
                    skipped.append((index, f"sample_data {sd['token']} has no lidarseg annotation"))
                else:
                    frames.append(
                        Frame(
                            index=index,
                            timestamp_ns=int(sd["timestamp"]) * 1000,
                            points_path=str(root / sd["filename"]),
                            labels_path=None if label_file is None else str(root / label_file),
                            pose=pose,
                        )
                    )
            token = samples[token].get("next", "")
            index += 1
        jobs.append(SequenceJob(split=split, sequence=name, frames=frames, skipped=skipped))
    return Plan(
        version=version,
        jobs=jobs,
        has_labels=has_labels,
        label_table=category_table(category_p),
        split_source=split_source,
    )


def load_frame(frame: Frame, label_table: np.ndarray) -> LoadedScan:
    """Read one ``.pcd.bin`` (+ lidarseg ``.bin``); validate sizes and counts."""
    data = read_float_records(frame.points_path, 5)
    ring = data[:, 4]
    if (ring < 0).any() or (ring > 65535).any() or (ring != np.round(ring)).any():
        raise BadScan(f"{frame.points_path}: ring values are not beam indices")
    labels = None
    if frame.labels_path is not None:
        raw = read_int_records(frame.labels_path, "u1", data.shape[0])
        labels = label_table[raw]
    return LoadedScan(points=np.ascontiguousarray(data[:, :4]), labels=labels, ring=ring.astype(np.uint16))


def loader(label_table: np.ndarray):
    """A picklable per-frame loader for the worker processes."""
    return functools.partial(load_frame, label_table=label_table)
