"""Expanding fleet SOURCES: folders, globs, @lists, nested ROS 2 bags, the output folder left out."""

from __future__ import annotations

import pytest

from harpnext.errors import HarpnextError
from pipeline.errors import CorruptLogError
from pipeline.fleet.discover import discover, output_rel
from pipeline.fleet.job import BAD_INPUT, INTERNAL, TRANSIENT, classify
from tests.helpers.fleet import write_fleet


def test_folder_glob_and_list(tmp_path):
    logs = write_fleet(tmp_path / "in", copies=2)
    (tmp_path / "in" / "notes.txt").write_text("not a log")
    found = discover([str(tmp_path / "in")], fmt="mcap")
    assert sorted(x.rel for x in found) == sorted(logs)
    assert [x.size for x in found] == sorted((x.size for x in found), reverse=True)  # largest first
    bag = next(x for x in found if x.rel == "day2/bag0")
    assert bag.uri.endswith("day2/bag0") and bag.size > 0 and bag.identity.startswith("mtime_ns=")

    by_glob = discover([str(tmp_path / "in" / "*.bag")], fmt="mcap")
    assert sorted(x.rel for x in by_glob) == ["old0.bag", "old1.bag"]

    listing = tmp_path / "logs.txt"
    listing.write_text("# drives\nin/day1/drive0.mcap\n\nin/day2/bag1   # a ROS 2 bag\n")
    assert sorted(x.rel for x in discover([f"@{listing}"], fmt="mcap")) == ["bag1", "drive0.mcap"]
    # the same log twice is one input
    twice = discover([str(tmp_path / "in"), str(tmp_path / "in" / "day1")], fmt="mcap")
    assert len(twice) == len(logs)


def test_output_folder_inside_the_sources_is_not_searched(tmp_path):
    logs = write_fleet(tmp_path / "in")
    out = tmp_path / "in" / "labelled"
    write_fleet(out)  # outputs of an earlier run would look like logs
    assert sorted(x.rel for x in discover([str(tmp_path / "in")], fmt="mcap", skip=out)) == sorted(logs)


def test_two_logs_with_one_output_and_nothing_found_are_refused(tmp_path):
    write_fleet(tmp_path / "in")
    (tmp_path / "in" / "old0.mcap").write_bytes((tmp_path / "in" / "day1" / "drive0.mcap").read_bytes())
    with pytest.raises(HarpnextError, match=r"would both be written to old0\.mcap"):
        discover([str(tmp_path / "in")], fmt="mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(HarpnextError, match="no logs found"):
        discover([str(tmp_path / "empty")], fmt="mcap")
    with pytest.raises(HarpnextError, match="no such file"):
        discover([str(tmp_path / "missing")], fmt="mcap")


def test_output_paths_and_failure_kinds():
    assert output_rel("a/b.bag", "mcap") == "a/b.mcap"
    assert output_rel("a/bag_folder", "parquet") == "a/bag_folder.parquet"
    assert classify(CorruptLogError("truncated")) == BAD_INPUT
    assert classify(OSError("connection reset")) == TRANSIENT
    assert classify(TimeoutError()) == TRANSIENT
    assert classify(ValueError("a bug")) == INTERNAL


def _every_kind(root):
    """One input of every kind ``harpnext label`` takes, and files that are not logs (names only)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = [
        "a.mcap", "cap.pcap", "cap.json", "lone.json", "notes.txt", "x.pcapng",
        "kitti/seq08/velodyne/000000.bin", "kitti/seq08/velodyne/000001.bin",
        "kitti/seq08/labels/000000.label",
        "scans/a.pcd", "scans/sub/b.ply", "scans/c.mcap", "ds/manifest.json", "ds/scans/0.npz",
        "bag/metadata.yaml", "bag/bag_0.db3",
    ]  # fmt: skip
    for rel in files:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"x")
    pq.write_table(pa.table({"v": [1]}), root / "other.parquet")  # not in the scan schema
    logs = ["a.mcap", "cap.pcap", "kitti/seq08/velodyne", "scans", "scans/c.mcap", "ds", "bag"]
    outputs = ["a.mcap", "cap.mcap", "kitti/seq08/velodyne.mcap", "scans.mcap", "scans/c.mcap", "ds.mcap"]
    skipped = {"lone.json", "notes.txt", "x.pcapng", "kitti/seq08/labels/000000.label", "other.parquet"}
    return logs, [*outputs, "bag.mcap"], skipped


def test_every_input_kind_of_label_and_the_files_skipped(tmp_path):
    from pipeline.fleet.discover import discover_all

    logs, outputs, skipped = _every_kind(tmp_path / "in")
    found = discover_all([str(tmp_path / "in")], fmt="mcap")
    assert sorted(x.rel for x in found.logs) == sorted(logs)
    assert sorted(output_rel(x.rel, "mcap") for x in found.logs) == sorted(outputs)
    scans = next(x for x in found.logs if x.rel == "scans")
    assert scans.size == 2  # its scan files, the sub-folder's too (as `harpnext label scans/` reads them)
    why = {s.path.split("/in/", 1)[1]: s.reason for s in found.skipped}
    assert set(why) == skipped and found.skipped_count == len(skipped)
    assert "pcapng" in why["x.pcapng"] and "scan schema" in why["other.parquet"]
    assert "not a log" in why["notes.txt"]
    # a file named as a source is a log, named by the same rule
    (only,) = discover([str(tmp_path / "in" / "cap.pcap")], fmt="parquet")
    assert output_rel(only.rel, "parquet") == "cap.parquet"


def test_one_naming_rule():
    assert output_rel("x.pcap", "mcap") == "x.mcap"
    assert output_rel("d/s.pcd.bin", "parquet") == "d/s.parquet"
    assert output_rel("day2/b", "mcap") == "day2/b.mcap"
    assert output_rel("run.v2", "mcap") == "run.v2.mcap"  # a folder keeps its dots


def test_skipped_files_past_the_shown_ones_are_counted_not_kept(tmp_path):
    from pipeline.fleet.discover import discover_all
    from pipeline.fleet.kinds import SHOWN_SKIPPED

    (tmp_path / "in" / "a").mkdir(parents=True)
    (tmp_path / "in" / "a" / "drive.mcap").write_bytes(b"x")
    for i in range(SHOWN_SKIPPED + 5):
        (tmp_path / "in" / ("a" if i % 2 else "") / f"note{i}.txt").write_text("")
    found = discover_all([str(tmp_path / "in"), str(tmp_path / "in" / "a" / "drive.mcap")], fmt="mcap")
    assert [x.rel for x in found.logs] == ["a/drive.mcap"]  # named twice, listed once
    assert len(found.skipped) == SHOWN_SKIPPED and found.skipped_count == SHOWN_SKIPPED + 5


def test_remote_folders_are_grouped_by_their_parents():
    from pipeline.fleet.remote_tree import _folder_of, _outermost

    assert _outermost({".", "a", "a/b"}) == ["."]
    assert _outermost({"a", "a/b", "c", "cc/d"}) == ["a", "c", "cc/d"]
    assert _folder_of("a/b/x.db3", {"a", "c"}) == "a" and _folder_of("cc/x", {"c"}) is None
    assert _folder_of("x.bin", {"."}) == "."
