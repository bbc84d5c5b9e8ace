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
