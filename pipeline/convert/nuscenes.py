"""nuScenes (lidarseg) -> harpnext dataset: keyframe LIDAR_TOP sweeps of each scene, labels mapped to
16 classes.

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
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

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


def quaternion_matrix(wxyz: npt.ArrayLike) -> np.ndarray:
    """3x3 rotation of a unit quaternion given as (w, x, y, z), nuScenes' order."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform(translation: npt.ArrayLike, rotation_wxyz: npt.ArrayLike) -> np.ndarray:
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


def _table(folder: Path, name: str) -> Path:
    """A table every nuScenes version folder holds; ``InputError`` where it is missing."""
    path = folder / f"{name}.json"
    if not path.is_file():
        raise InputError(f"{path} is missing; not a complete nuScenes table folder")
    return path


def _optional_table(folder: Path, name: str) -> Path | None:
    """A table a version folder may lack (lidarseg, category); None where it does."""
    path = folder / f"{name}.json"
    return path if path.is_file() else None


def _rows(path: Path) -> Iterator[dict]:
    """The rows of a table, streamed; ``InputError`` where the file cannot be read."""
    try:
        yield from iter_json_array(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None


def _field(row: dict, key: str, path: Path) -> Any:
    """``row[key]`` (any JSON value); ``InputError`` naming the table where the row lacks it."""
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


@dataclass(frozen=True)
class _Tables:
    """The table files of one version folder (lidarseg and category may be absent)."""

    folder: Path
    sensor: Path
    calibrated_sensor: Path
    sample_data: Path
    ego_pose: Path
    scene: Path
    sample: Path
    lidarseg: Path | None
    category: Path | None

    @classmethod
    def find(cls, folder: Path) -> _Tables:
        """The tables of ``folder``; ``InputError`` naming the first required one that is missing."""
        names = ("sensor", "calibrated_sensor", "sample_data", "ego_pose", "scene", "sample")
        sensor, calibrated_sensor, sample_data, ego_pose, scene, sample = (_table(folder, n) for n in names)
        optional = _optional_table(folder, "lidarseg"), _optional_table(folder, "category")
        return cls(folder, sensor, calibrated_sensor, sample_data, ego_pose, scene, sample, *optional)


@dataclass(frozen=True)
class _LidarIndex:
    """The rows a scene's sample chain is joined with, keyed by token."""

    calib: dict[str, np.ndarray]  # calibrated_sensor token -> LiDAR -> ego transform
    keyframes: dict[str, dict]  # sample token -> its LIDAR_TOP keyframe sample_data row
    ego: dict[str, np.ndarray]  # ego_pose token -> ego -> world transform, for the keyframes only
    samples: dict[str, dict]  # sample token -> sample row
    lidarseg: dict[str, str]  # sample_data token -> lidarseg file


def plan(root: Path, version: str | None = None, scenes: list[str] | None = None) -> Plan:
    """Join the tables into one job per scene: its keyframes in order with files, timestamps and poses."""
    root = Path(root)
    found = find_version(root, version)
    tables = _Tables.find(root / found)
    index = _index(tables)
    has_labels = bool(index.lidarseg)
    if not has_labels:
        warn(f"{tables.folder}: no lidarseg annotations; scans are converted without labels")
    scene_rows = _select_scenes(tables, scenes)
    split_of, split_source = _splits(found)
    jobs = []
    for scene in scene_rows:
        name = scene["name"]
        split = split_of.get(name)
        if split is None:
            warn(f"scene {name} is in no official {found} split list; it goes to split 'other'")
            split = "other"
        jobs.append(_scene_job(scene, split, tables, index, root, has_labels))
    return Plan(
        version=found,
        jobs=jobs,
        has_labels=has_labels,
        label_table=category_table(tables.category),
        split_source=split_source,
    )


def _index(t: _Tables) -> _LidarIndex:
    """Read the tables once, keeping the LIDAR_TOP rows (sample_data and ego_pose are streamed: millions of
    rows in trainval, a few thousand kept)."""
    lidar_sensors = {_field(r, "token", t.sensor) for r in _rows(t.sensor) if r.get("channel") == CHANNEL}
    if not lidar_sensors:
        raise InputError(f"{t.sensor}: no {CHANNEL} sensor")
    cs = t.calibrated_sensor
    calib = {
        r["token"]: transform(_field(r, "translation", cs), _field(r, "rotation", cs))
        for r in _rows(cs)
        if r.get("sensor_token") in lidar_sensors
    }
    keys = ("token", "ego_pose_token", "calibrated_sensor_token", "timestamp", "filename")
    keyframes: dict[str, dict] = {}
    for r in _rows(t.sample_data):
        if r.get("calibrated_sensor_token") in calib and r.get("is_key_frame", False):
            keyframes[_field(r, "sample_token", t.sample_data)] = {
                k: _field(r, k, t.sample_data) for k in keys
            }
    needed = {r["ego_pose_token"] for r in keyframes.values()}
    ego = {
        r["token"]: transform(_field(r, "translation", t.ego_pose), _field(r, "rotation", t.ego_pose))
        for r in _rows(t.ego_pose)
        if r.get("token") in needed
    }
    samples = {_field(r, "token", t.sample): r for r in _rows(t.sample)}
    lidarseg = {}
    if t.lidarseg is not None:
        seg = t.lidarseg
        lidarseg = {_field(r, "sample_data_token", seg): _field(r, "filename", seg) for r in _rows(seg)}
    return _LidarIndex(calib, keyframes, ego, samples, lidarseg)


def _select_scenes(t: _Tables, scenes: list[str] | None) -> list[dict]:
    """The scene rows by name, only ``scenes`` where given (``InputError`` for a name not in the table)."""
    scene_rows = sorted(_rows(t.scene), key=lambda r: str(_field(r, "name", t.scene)))
    if scenes is None:
        return scene_rows
    unknown = sorted(set(scenes) - {r["name"] for r in scene_rows})
    if unknown:
        raise InputError(f"--scenes: no scene {', '.join(unknown)} in {t.folder}")
    return [r for r in scene_rows if r["name"] in set(scenes)]


def _splits(version: str) -> tuple[dict[str, str], str]:
    """Scene name -> split from the official lists of ``version`` (of every list for an unknown version),
    and where that came from."""
    lists = official_splits()
    split_of = {
        name: split
        for split, list_name in VERSION_SPLITS.get(version, {}).items()
        for name in lists[list_name]
    }
    if version in VERSION_SPLITS:
        return split_of, f"official nuScenes scene lists of {version}"
    for split in ("train", "val", "test"):
        split_of.update(dict.fromkeys(lists[split], split))
    return split_of, "official nuScenes train/val/test scene lists"


def _scene_job(
    scene: dict, split: str, t: _Tables, index: _LidarIndex, root: Path, has_labels: bool
) -> SequenceJob:
    """The scene's keyframes along its sample chain; samples without a usable keyframe are skipped."""
    frames: list[Frame] = []
    skipped: list[tuple[int, str]] = []
    for position, token in enumerate(_sample_chain(scene, t, index.samples)):
        frame = _keyframe(position, token, index, root, has_labels)
        if isinstance(frame, Frame):
            frames.append(frame)
        else:
            skipped.append((position, frame))
    return SequenceJob(split=split, sequence=scene["name"], frames=frames, skipped=skipped)


def _sample_chain(scene: dict, t: _Tables, samples: dict[str, dict]) -> Iterator[str]:
    """The scene's sample tokens from first to last; ``InputError`` where the chain breaks or loops."""
    token = _field(scene, "first_sample_token", t.scene)
    seen = set()
    while token:
        if token in seen or token not in samples:
            raise InputError(f"{t.sample}: broken sample chain in scene {scene['name']} at {token!r}")
        seen.add(token)
        yield token
        token = samples[token].get("next", "")


def _keyframe(position: int, token: str, index: _LidarIndex, root: Path, has_labels: bool) -> Frame | str:
    """The frame of sample ``token``, or why it is skipped."""
    sd = index.keyframes.get(token)
    if sd is None:
        return f"sample {token} has no {CHANNEL} keyframe in sample_data"
    if sd["ego_pose_token"] not in index.ego:
        return f"sample_data {sd['token']}: ego_pose {sd['ego_pose_token']} missing"
    pose = index.ego[sd["ego_pose_token"]] @ index.calib[sd["calibrated_sensor_token"]]
    label_file = index.lidarseg.get(sd["token"])
    if has_labels and label_file is None:
        return f"sample_data {sd['token']} has no lidarseg annotation"
    return Frame(
        index=position,
        timestamp_ns=int(sd["timestamp"]) * 1000,
        points_path=str(root / sd["filename"]),
        labels_path=None if label_file is None else str(root / label_file),
        pose=pose,
        token=sd["token"],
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


def loader(label_table: np.ndarray) -> Callable[[Frame], LoadedScan]:
    """A picklable per-frame loader for the worker processes."""
    return functools.partial(load_frame, label_table=label_table)
