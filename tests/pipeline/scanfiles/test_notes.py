"""What a reader changed reaches the user: ``info``'s notes, the label job's words and its metadata."""

from __future__ import annotations

import json

import laspy
import numpy as np

from pipeline.info import format_info, inspect_log
from pipeline.label.metadata import _source_notes_metadata
from pipeline.sources import open_source


def _map_las(path, n=200):
    rng = np.random.default_rng(3)
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([600_000.0, 5_200_000.0, 0.0])
    las = laspy.LasData(header)
    xyz = rng.normal(scale=20.0, size=(n, 3)) + np.array([600_200.0, 5_200_300.0, 40.0])
    las.x, las.y, las.z = xyz.T
    las.intensity = rng.integers(0, 256, n).astype(np.uint16)
    las.write(path)


def test_a_map_las_says_its_offset_in_info_and_in_the_metadata(tmp_path):
    _map_las(tmp_path / "tile.las")
    info = inspect_log(tmp_path / "tile.las")
    assert len(info["notes"]) == 2
    assert info["notes"][0].startswith("tile.las: map coordinates, recentred: (600")
    assert "8-bit" in info["notes"][1]
    assert f"note:       {info['notes'][0]}" in format_info(info)
    with open_source(tmp_path / "tile.las") as src:
        assert src.notes == info["notes"]  # said by the label job before it starts
        list(src.records())
        assert json.loads(_source_notes_metadata(src)["source_notes"]) == info["notes"]


def test_no_notes_no_metadata_key(tmp_path):
    np.zeros((10, 4), np.float32).tofile(tmp_path / "000000.bin")
    with open_source(tmp_path / "000000.bin") as src:
        list(src.records())
        assert src.notes == [] and _source_notes_metadata(src) == {}
