"""The output format chosen by ``--format`` or by the output's suffix."""

from __future__ import annotations

from pathlib import Path

import pytest

from harpnext.errors import InputError
from pipeline.sinks.base import FOLDER_FORMATS, FORMATS, SUFFIXES, output_format


def test_the_format_lists_agree():
    assert FORMATS == ("mcap", "parquet", "semantickitti", "nuscenes-lidarseg")
    assert set(FOLDER_FORMATS) == set(FORMATS) - set(SUFFIXES.values())
    assert SUFFIXES == {".mcap": "mcap", ".parquet": "parquet"}


@pytest.mark.parametrize(
    ("path", "fmt"),
    [("out.mcap", "mcap"), ("out.parquet", "parquet"), ("dir/OUT.MCAP", "mcap"), ("x.Parquet", "parquet")],
)
def test_the_suffix_picks_the_format(path, fmt):
    assert output_format(path) == fmt
    assert output_format(Path(path), None) == fmt


@pytest.mark.parametrize("path", ["out.csv", "out", "out.mcap.gz", "mcap"])
def test_an_unknown_suffix_is_refused_with_the_choices(path):
    with pytest.raises(InputError) as info:
        output_format(path)
    assert str(info.value) == (
        f"{path}: output must end in .mcap or .parquet, or pass --format semantickitti / "
        "nuscenes-lidarseg for a benchmark submission folder"
    )


@pytest.mark.parametrize("fmt", ["semantickitti", "nuscenes-lidarseg"])
def test_a_folder_format_takes_any_path(fmt):
    assert output_format("out", fmt) == fmt
    assert output_format("out.mcap", fmt) == fmt


@pytest.mark.parametrize(("path", "fmt"), [("a.mcap", "mcap"), ("a.PARQUET", "parquet")])
def test_a_file_format_given_explicitly_must_match_the_suffix(path, fmt):
    assert output_format(path, fmt) == fmt


@pytest.mark.parametrize(("path", "fmt"), [("a.parquet", "mcap"), ("a", "parquet"), ("a.mcap", "parquet")])
def test_a_file_format_with_another_suffix_is_refused(path, fmt):
    with pytest.raises(InputError) as info:
        output_format(path, fmt)
    assert str(info.value) == f"{path}: a {fmt} output must end in .{fmt}"


@pytest.mark.parametrize("fmt", ["csv", "MCAP", "", "kitti"])
def test_an_unknown_format_is_refused_with_the_choices(fmt):
    with pytest.raises(InputError) as info:
        output_format("out.mcap", fmt)
    assert str(info.value) == (
        f"unknown output format {fmt!r}; choose mcap, parquet, semantickitti, nuscenes-lidarseg"
    )
