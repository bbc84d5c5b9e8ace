"""A converted dataset folder (``harpnext convert`` output: ``manifest.json`` + ``<split>/<seq>.parquet``)
as a source, and a single scan-schema Parquet file (the labeller's own output) likewise.

Each scan becomes one PointCloud2 record (ROS 2 CDR) on topic ``/<split>/<sequence>`` with fields
x, y, z, intensity (+ ring, time when stored); intensity is in the label set's scale already, so
the labeller's automatic rule maps it to the preset's range. ``scan_meta`` carries the split,
sequence, frame index, ground truth, pose and (nuScenes) lidar token of every scan.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpnext.data.layout import META_SEQUENCE, META_SPLIT
from harpnext.errors import InputError
from pipeline.errors import LogError
from pipeline.pointcloud.message import cloud_channel, pointcloud2_cdr
from pipeline.records import MessageRecord, Record
from pipeline.sources.base import ClosingSource
from pipeline.sources.scan_meta import ScanMeta

#: footer key of a sequence file: JSON {frame_index: nuScenes lidar sample_data token}
META_TOKENS = "harpnext.lidar_tokens"


def is_scan_parquet(path: Path) -> bool:
    """A Parquet file whose footer says it is in the scan schema."""
    if not (path.is_file() and path.suffix == ".parquet"):
        return False
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return False
    return meta.get(b"harpnext.schema") == b"harpnext.scan"


def _flat(table: pa.Table, name: str) -> np.ndarray | None:
    if name not in table.column_names:
        return None
    col = table.column(name).combine_chunks()
    if col.null_count:
        return None
    return col.flatten().to_numpy(zero_copy_only=False)


class DatasetSource(ClosingSource):
    """Every scan of every split of a dataset folder, or of one scan-schema Parquet file."""

    container = "dataset"
    profile = "ros2"
    library = "harpnext dataset"

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.is_dir():
            from harpnext.data.reader import read_manifest

            manifest = read_manifest(self.path)
            self.labelset = str(manifest["labelset"])
            self.dataset = str(manifest.get("dataset", self.path.name))
            self.files = [
                (split, self.path / entry["path"])
                for split, info in sorted(manifest["splits"].items())
                for entry in info["files"]
            ]
        else:
            meta = pq.read_schema(self.path).metadata or {}
            self.labelset = meta.get(b"harpnext.labelset", b"").decode()
            self.dataset = self.path.stem
            self.container = "scan-parquet"
            self.files = [(meta.get(META_SPLIT.encode(), b"").decode() or None, self.path)]
        if not self.files:
            raise LogError(f"{self.path}: the dataset holds no sequence files")
        self._total = 0
        for _, f in self.files:
            try:
                self._total += pq.read_metadata(f).num_rows
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"{f}: cannot read Parquet footer ({exc})") from None
        self._done = 0
        self._meta: dict[tuple[str, int], ScanMeta] = {}

    def scan_meta(self, topic: str, index: int) -> ScanMeta | None:
        return self._meta.get((topic, index))

    def records(self) -> Iterator[Record]:
        channels: dict[str, int] = {}
        counts: dict[str, int] = {}
        for split, f in self.files:
            pf = pq.ParquetFile(f)
            try:
                kv = pf.metadata.metadata or {}
                tokens = json.loads(kv.get(META_TOKENS.encode(), b"{}"))
                file_seq = kv.get(META_SEQUENCE.encode(), b"").decode() or None
                for g in range(pf.num_row_groups):
                    table = pf.read_row_group(g)
                    for row in range(table.num_rows):
                        yield self._record(table.slice(row, 1), split, file_seq, tokens, channels, counts)
            finally:
                pf.close()

    def _record(
        self,
        table: pa.Table,
        split: str | None,
        file_seq: str | None,
        tokens: dict[str, str],
        channels: dict[str, int],
        counts: dict[str, int],
    ) -> MessageRecord:
        """One scan (a one-row table) as a cloud record on its sequence's topic; notes its ScanMeta."""
        sequence = file_seq or str(table.column("sequence")[0].as_py())
        topic = f"/{split}/{sequence}" if split else f"/{sequence}".replace("//", "/")
        cid = channels.setdefault(topic, len(channels) + 1)
        index = counts.get(topic, 0)
        counts[topic] = index + 1
        frame_index = int(table.column("frame_index")[0].as_py())
        stamp = int(table.column("timestamp_ns")[0].as_py())
        cols = {
            n: v for n in ("x", "y", "z", "intensity", "ring", "time") if (v := _flat(table, n)) is not None
        }
        if "x" not in cols:
            raise LogError(f"{self.path}: scan {frame_index} of {topic} has no x column")
        dtype = [(n, "<u2" if n == "ring" else "<f4") for n in cols]
        points = np.empty(cols["x"].shape[0], dtype=dtype)
        for n, v in cols.items():
            points[n] = v
        pose = table.column("pose")[0].as_py()
        self._meta[(topic, index)] = ScanMeta(
            sequence=sequence,
            stem=f"{frame_index:06d}",
            split=split,
            token=tokens.get(str(frame_index)),
            labels=_flat(table, "label"),
            pose=None if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4),
        )
        self._done += 1
        frame_id = str(table.column("frame_id")[0].as_py() or "lidar")
        data = pointcloud2_cdr(points, frame_id, stamp)
        return MessageRecord(cloud_channel(cid, topic), stamp, stamp, index, data)

    def progress(self) -> float | None:
        return self._done / self._total if self._total else None
