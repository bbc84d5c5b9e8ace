"""``--salvage`` on a truncated ROS 1 bag or sqlite3 ROS 2 bag: one account of the log, in one line
(scans labelled, scans lost, why), and an error carrying that line when nothing could be labelled."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from harpnext import Segmenter
from pipeline.errors import LogError
from pipeline.label import LabelOptions, run_label
from tests.helpers.logs import make_cloud, write_ros1_bag, write_ros2_bag
from tests.helpers.training import MICRO_PRESET

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CLOUDS = {"/points": [make_cloud("plain", 300, seed=i) for i in range(4)]}


@pytest.fixture(scope="module")
def seg() -> Segmenter:
    torch.manual_seed(0)
    return Segmenter(MICRO_PRESET, device="cpu")


def _cut_bag(tmp_path: Path, fraction: float) -> Path:
    full, cut = tmp_path / "full.bag", tmp_path / f"cut{fraction}.bag"
    if not full.exists():
        write_ros1_bag(full, CLOUDS, chatter=1, chunk_threshold=4000)
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    return cut


def _cut_db3(tmp_path: Path, keep_bytes_off: int) -> Path:
    full, cut = tmp_path / "full", tmp_path / "cut"
    write_ros2_bag(full, CLOUDS, chatter=1)
    cut.mkdir()
    shutil.copy(full / "metadata.yaml", cut / "metadata.yaml")
    (db,) = full.glob("*.db3")
    data = db.read_bytes()
    (cut / db.name).write_bytes(data[: len(data) - keep_bytes_off])
    return cut


def _label(seg: Segmenter, inp: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    capsys.readouterr()
    opts = LabelOptions(inp, inp.with_suffix(".out.mcap"), salvage=True, quiet=False, progress=False)
    s = run_label(opts, segmenter=seg)
    return s.scans, [line for line in capsys.readouterr().err.splitlines() if "salvag" in line]


def test_a_truncated_ros1_bag_says_once_what_was_labelled_and_lost(tmp_path, seg, capsys):
    scans, lines = _label(seg, _cut_bag(tmp_path, 0.6), capsys)
    assert 0 < scans < 4
    assert lines == [lines[0]] and lines[0].startswith(f"  salvaged: {scans} scans labelled; scans lost: ")
    assert "why: " in lines[0] and "truncated record" in lines[0]


def test_a_bag_cut_before_its_first_scan_is_an_error_with_the_same_account(tmp_path, seg):
    with pytest.raises(LogError) as err:
        run_label(LabelOptions(_cut_bag(tmp_path, 0.02), tmp_path / "o.mcap", salvage=True), segmenter=seg)
    text = str(err.value)
    assert "salvaged: 0 scans labelled; scans lost: " in text and "why: " in text
    assert "no point clouds" not in text and not (tmp_path / "o.mcap").exists()


def test_a_truncated_db3_says_once_what_was_labelled_and_lost(tmp_path, seg, capsys):
    scans, lines = _label(seg, _cut_db3(tmp_path, 2000), capsys)
    assert len(lines) == 1 and "warning" not in lines[0]
    assert lines[0].startswith(f"  salvaged: {scans} scans labelled; scans lost: those from message ")
    assert "why: ros2-bag breaks at message " in lines[0]
