"""SemanticKITTI -> harpnext dataset: every scan of each sequence, labels mapped to the 19 classes.

Layout: ``ROOT/sequences/NN/velodyne/NNNNNN.bin`` (float32 x, y, z, remission),
``labels/NNNNNN.label`` (uint32: lower 16 bits semantic id, upper 16 bits instance id), ``poses.txt``
(3x4 camera poses, one line per scan), ``calib.txt`` (``Tr:`` velodyne -> camera) and ``times.txt``.
The LiDAR pose is inv(Tr)·pose·Tr. Test sequences (11-21) have no labels and are converted without.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harpnext.data.labelsets import get_labelset
from harpnext.errors import InputError
from pipeline.convert.common import (
    Frame,
    LoadedScan,
    SequenceJob,
    read_float_records,
    read_int_records,
    warn,
)

LABELSET = "semantickitti19"
FRAME_ID = "velodyne"
SPLITS = {
    **{f"{i:02d}": "train" for i in (0, 1, 2, 3, 4, 5, 6, 7, 9, 10)},
    "08": "val",
    **{f"{i:02d}": "test" for i in range(11, 22)},
}
SCAN_PERIOD_NS = 100_000_000  # 10 Hz, used only where times.txt is missing


def sequences_dir(root: Path) -> Path:
    """``ROOT/sequences`` (ROOT may also be the ``sequences`` folder itself)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"SemanticKITTI root {root} is not a folder")
    if (root / "sequences").is_dir():
        return root / "sequences"
    if any((p / "velodyne").is_dir() for p in root.iterdir() if p.is_dir()):
        return root
    raise InputError(f"{root}: no sequences/NN/velodyne/ folders; not a SemanticKITTI root")


def read_matrices(path: Path, what: str) -> np.ndarray:
    """Rows of 12 numbers (3x4 row-major) -> (K, 4, 4)."""
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
        values = np.array(rows, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable {what} ({exc})") from None
    if values.ndim != 2 or values.shape[1] != 12 or not np.isfinite(values).all():
        raise InputError(f"{path}: each line of a {what} file must hold 12 finite numbers")
    out = np.tile(np.eye(4), (len(values), 1, 1))
    out[:, :3, :4] = values.reshape(-1, 3, 4)
    return out


def read_calib_tr(path: Path) -> np.ndarray:
    """The ``Tr:`` (velodyne -> left camera) transform of a KITTI odometry ``calib.txt`` as 4x4."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None
    for line in lines:
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            try:
                v = np.array(rest.split(), dtype=np.float64)
            except ValueError:
                v = np.empty(0)
            if v.shape != (12,) or not np.isfinite(v).all():
                raise InputError(f"{path}: Tr must hold 12 finite numbers")
            tr = np.eye(4)
            tr[:3, :4] = v.reshape(3, 4)
            return tr
    raise InputError(f"{path}: no 'Tr:' line")


def lidar_poses(poses_path: Path, calib_path: Path) -> np.ndarray:
    """(K, 4, 4) LiDAR -> world poses: inv(Tr) · camera pose · Tr."""
    tr = read_calib_tr(calib_path)
    return np.linalg.inv(tr) @ read_matrices(poses_path, "pose") @ tr


def read_times(path: Path) -> np.ndarray:
    """``times.txt`` (seconds per scan) as int64 nanoseconds."""
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable times ({exc})") from None
    if not np.isfinite(values).all():
        raise InputError(f"{path}: times must be finite")
    return np.round(values * 1e9).astype(np.int64)


@dataclass
class Plan:
    jobs: list[SequenceJob]
    labelled_sequences: list[str]


def plan(root: Path, sequences: list[str] | None = None) -> Plan:
    """One job per sequence with every scan's files, timestamp and pose."""
    seq_root = sequences_dir(root)
    jobs, labelled = [], []
    for name in _select_sequences(seq_root, sequences):
        job, has_labels = _sequence_job(seq_root / name, name)
        jobs.append(job)
        if has_labels:
            labelled.append(name)
    return Plan(jobs=jobs, labelled_sequences=labelled)


def _select_sequences(seq_root: Path, sequences: list[str] | None) -> list[str]:
    """The sequence folders with scans, only ``sequences`` (``8`` = ``08``) where given."""
    found = sorted(p.name for p in seq_root.iterdir() if (p / "velodyne").is_dir())
    if sequences is not None:
        wanted = [s.zfill(2) if s.isdigit() else s for s in sequences]
        unknown = sorted(set(wanted) - set(found))
        if unknown:
            raise InputError(f"--sequences: no sequence {', '.join(unknown)} in {seq_root}")
        found = [s for s in found if s in set(wanted)]
    if not found:
        raise InputError(f"{seq_root}: no sequences with a velodyne/ folder")
    return found


def _sequence_job(folder: Path, name: str) -> tuple[SequenceJob, bool]:
    """The job of one sequence folder, and whether it has labels; what is missing is warned about."""
    split = SPLITS.get(name)
    if split is None:
        warn(f"sequence {name} is in no SemanticKITTI split; it goes to split 'other'")
        split = "other"
    scans = sorted(folder.glob("velodyne/*.bin"))
    poses = _sequence_poses(folder, len(scans))
    times = None
    if (folder / "times.txt").is_file():
        times = read_times(folder / "times.txt")
    else:
        warn(f"{folder}: no times.txt; timestamps assume 10 Hz")
    has_labels = (folder / "labels").is_dir()
    if not has_labels and split in ("train", "val"):
        warn(f"{folder}: no labels/ folder; sequence {name} is converted without labels")
    job = SequenceJob(split=split, sequence=name, frames=[], skipped=[])
    for scan in scans:
        frame = _scan_frame(folder, scan, poses, times, has_labels)
        if isinstance(frame, Frame):
            job.frames.append(frame)
        else:
            job.skipped.append(frame)
    return job, has_labels


def _sequence_poses(folder: Path, scans: int) -> np.ndarray | None:
    """The LiDAR poses of a sequence from its poses.txt and calib.txt (None, warned, where either is
    missing)."""
    if not ((folder / "poses.txt").is_file() and (folder / "calib.txt").is_file()):
        warn(f"{folder}: no poses.txt and calib.txt; poses are null")
        return None
    poses = lidar_poses(folder / "poses.txt", folder / "calib.txt")
    if len(poses) != scans:
        warn(
            f"{folder / 'poses.txt'}: {len(poses)} poses for {scans} scans; "
            "scans without a pose get a null pose"
        )
    return poses


def _scan_frame(
    folder: Path, scan: Path, poses: np.ndarray | None, times: np.ndarray | None, has_labels: bool
) -> Frame | tuple[int, str]:
    """The frame of one ``velodyne/NNNNNN.bin``, or (frame index, why it is skipped)."""
    try:
        index = int(scan.stem)
    except ValueError:
        return (-1, f"{scan}: file name is not a frame number")
    if times is not None and index >= len(times):
        return (index, f"{folder / 'times.txt'} has no time for frame {index}")
    return Frame(
        index=index,
        timestamp_ns=int(times[index]) if times is not None else index * SCAN_PERIOD_NS,
        points_path=str(scan),
        labels_path=str(folder / "labels" / f"{scan.stem}.label") if has_labels else None,
        pose=poses[index] if poses is not None and index < len(poses) else None,
    )


def load_frame(frame: Frame, label_table: np.ndarray) -> LoadedScan:
    """Read one ``.bin`` scan and its ``.label``; semantic id = lower 16 bits, mapped to the 19 classes."""
    points = read_float_records(frame.points_path, 4)
    labels = None
    if frame.labels_path is not None:
        packed = read_int_records(frame.labels_path, "<u4", points.shape[0])
        labels = label_table[packed & 0xFFFF]
    return LoadedScan(points=points, labels=labels)


def loader() -> Callable[[Frame], LoadedScan]:
    """A picklable per-frame loader for the worker processes."""
    return functools.partial(load_frame, label_table=get_labelset(LABELSET).lookup_table(1 << 16))
