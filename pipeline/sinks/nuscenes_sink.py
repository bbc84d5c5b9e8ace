"""nuScenes lidarseg challenge submission layout, for a converted nuScenes dataset as input:

    OUT/lidarseg/<split>/<lidar_sample_data_token>_lidarseg.bin   one uint8 per point, class 1..16
    OUT/<split>/submission.json                                     {"meta": {use_camera, use_lidar, ...}}

The class index is the challenge's (``submission_id`` in ``schemas/labelsets/nuscenes16.json``:
our class id + 1; 0 is not allowed). A point the network left out (255, non-finite or zero depth)
gets the scan's most frequent predicted class, since the challenge has no "unknown". The lidar
token of each scan comes from the converter (``harpnext convert nuscenes`` stores it per sequence).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import cast

import numpy as np

from harpnext.errors import InputError
from pipeline.records import Record
from pipeline.sinks.atomic_folder import AtomicFolder
from pipeline.sinks.base import LabelledScan
from pipeline.sinks.semantickitti_sink import submission_table
from pipeline.sources.scan_meta import ScanMetaSource

SUBMISSION_META = {
    "use_camera": False,
    "use_lidar": True,
    "use_radar": False,
    "use_map": False,
    "use_external": False,
}


class NuScenesLidarsegSink:
    """Writes one ``<token>_lidarseg.bin`` per scan plus ``submission.json`` per split."""

    def __init__(self, path: str | Path, *, source: object, labelset: str, overwrite: bool = False):
        if labelset != "nuscenes16":
            raise InputError(f"the nuScenes lidarseg layout needs nuscenes weights; these predict {labelset}")
        if getattr(source, "container", "") != "dataset":
            raise InputError(
                "the nuScenes lidarseg layout needs a converted nuScenes dataset as input "
                "(harpnext convert nuscenes ... -o DS), which carries each scan's lidar token"
            )
        self.path = Path(path)
        self.source = cast(ScanMetaSource, source)  # a dataset source knows each scan's ScanMeta
        self.table = submission_table(labelset).astype(np.uint8)
        self._folder = AtomicFolder(self.path, overwrite)
        self.messages = 0
        self.labelled_topics: dict[str, str] = {}
        self.splits: set[str] = set()

    def copy(self, record: Record) -> None:
        pass

    def add_scan(self, scan: LabelledScan) -> None:
        meta = self.source.scan_meta(scan.record.channel.topic, scan.record.sequence)
        if meta is None or not meta.token:
            raise InputError(
                f"scan {scan.frame_index} of {scan.record.channel.topic} has no lidar token; "
                "reconvert the dataset with this version of harpnext convert nuscenes"
            )
        labels = scan.labels
        left_out = labels == 255
        if left_out.any():
            kept = labels[~left_out]
            fill = int(np.bincount(kept, minlength=1).argmax()) if kept.size else 0
            labels = np.where(left_out, np.uint8(fill), labels)
        split = meta.split or "test"
        target = self._folder.tmp / "lidarseg" / split / f"{meta.token}_lidarseg.bin"
        target.parent.mkdir(parents=True, exist_ok=True)
        self.table[labels].tofile(target)
        self.splits.add(split)
        self.messages += 1

    def commit(self, metadata: dict[str, str]) -> None:
        for split in sorted(self.splits):
            folder = self._folder.tmp / split
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "submission.json").write_text(json.dumps({"meta": SUBMISSION_META}, indent=2) + "\n")
        self._folder.commit()

    def abort(self) -> None:
        self._folder.abort()
