"""``harpnext synth --dataset``: the scans written as a harpnext dataset, read back with ScanDataset."""

from __future__ import annotations

import numpy as np

from harpnext.data import ScanDataset
from pipeline.cli import main
from pipeline.synth.drive import Drive


def test_dataset_output_reads_back(tmp_path, capsys):
    root = tmp_path / "ds"
    assert (
        main(
            [
                "synth",
                "--scans",
                "2",
                "--seed",
                "6",
                "--dataset",
                str(root),
                "--split",
                "val",
                "--quiet",
            ]
        )
        == 0
    )
    assert main(["synth", "--scans", "2", "--seed", "8", "--dataset", str(root), "--quiet"]) == 0
    val = ScanDataset(root, split="val")
    assert len(val) == 2 and len(ScanDataset(root, split="train")) == 2
    assert val.labelset.name == "nuscenes16"
    drive = Drive(seed=6, scans=2)
    for i in range(2):
        points, labels = val[i]
        scan = drive.scan(i)
        assert np.array_equal(points, scan.points) and np.array_equal(labels, scan.label)
    row = val.read_scan(1)
    assert row["sequence"] == "synth-6" and row["dataset"] == "synth" and row["frame_id"] == "lidar"
    assert np.array_equal(np.asarray(row["ring"]), drive.scan(1).ring)
    assert np.allclose(np.asarray(row["pose"]).reshape(4, 4), drive.scan(1).sensor_pose)
    assert val.manifest["labelset"] == "nuscenes16"
    # re-running the same seed resumes: the finished sequence is kept, not rewritten
    before = (root / "val" / "synth-6.parquet").stat().st_mtime_ns
    assert main(["synth", "--scans", "2", "--seed", "6", "--dataset", str(root), "--split", "val"]) == 0
    assert "skipping" in capsys.readouterr().err
    assert (root / "val" / "synth-6.parquet").stat().st_mtime_ns == before
