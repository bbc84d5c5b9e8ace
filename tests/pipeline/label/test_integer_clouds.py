"""PointCloud2 with integer x/y/z (and no intensity) decodes and labels; no input ends in exit 3."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from pipeline.pointcloud import codec_for, xyz_intensity
from pipeline.records import MessageRecord
from pipeline.sources.factory import open_source
from tests.helpers.logs import Layout, SampleCloud, make_weights, read_mcap, write_ros2_mcap
from tests.helpers.training import MICRO_PRESET


def _int_cloud(kind: str, n: int = 200, seed: int = 0) -> tuple[SampleCloud, np.ndarray]:
    size = np.dtype(kind).itemsize
    lay = Layout([("x", kind, 0, 1), ("y", kind, size, 1), ("z", kind, 2 * size, 1)], 3 * size)
    xyz = np.random.default_rng(seed).integers(0 if kind[0] == "u" else -20, 20, size=(n, 3))
    return SampleCloud(lay, xyz.astype("<" + kind).tobytes(), n, xyz.astype(np.float64), None, 1_000), xyz


@pytest.mark.parametrize("kind", ["i4", "i2", "u2", "i1", "u1", "f8"])
def test_integer_xyz_decodes_as_coordinates(tmp_path, kind):
    cloud, xyz = _int_cloud(kind)
    inp = tmp_path / "int.mcap"
    write_ros2_mcap(inp, {"/points": [cloud]}, chatter=0)
    with open_source(inp) as src:
        (rec,) = [r for r in src.records() if isinstance(r, MessageRecord)]
    ch = rec.channel
    decoded = codec_for(ch.schema.name, ch.schema.encoding, ch.schema.data, ch.message_encoding).decode(
        rec.data
    )
    points = xyz_intensity(decoded, None, 1.0)
    assert points.dtype == np.float32
    np.testing.assert_array_equal(points[:, :3], xyz)
    assert (points[:, 3] == 0).all()


def test_int32_xyz_without_intensity_labels_into_mcap_and_parquet(tmp_path, capsys):
    import torch

    torch.set_num_threads(1)
    cloud, xyz = _int_cloud("i4")
    inp = tmp_path / "int.mcap"
    write_ros2_mcap(inp, {"/points": [cloud]}, chatter=0)
    weights = make_weights(tmp_path / "w.safetensors", MICRO_PRESET)
    for out in (tmp_path / "out.mcap", tmp_path / "out.parquet"):
        code = main(["label", str(inp), "-o", str(out), "--weights", str(weights), "--device", "cpu", "-q"])
        assert code == 0, capsys.readouterr().err
    assert len([m for m in read_mcap(tmp_path / "out.mcap")["messages"] if m[0] == "/points/labelled"]) == 1
    row = pq.read_table(tmp_path / "out.parquet").to_pylist()[0]
    np.testing.assert_array_equal(np.asarray(row["x"], dtype=np.float64), xyz[:, 0])
    assert len(row["label"]) == 200
