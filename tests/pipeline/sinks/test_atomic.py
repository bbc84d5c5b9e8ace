"""The pipeline's checked atomic output file: what it refuses, and that the target is whole or absent."""

from __future__ import annotations

import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.sinks.atomic import AtomicFile, check_output


def test_check_output_accepts_a_new_file_in_an_existing_folder(tmp_path):
    check_output(tmp_path / "new.mcap", overwrite=False)
    check_output(tmp_path / "new.mcap", overwrite=True)


def test_check_output_refuses_an_existing_file_unless_overwriting(tmp_path):
    target = tmp_path / "out.mcap"
    target.write_bytes(b"old")
    with pytest.raises(OutputExistsError, match=r"out\.mcap exists; pass --overwrite to replace it"):
        check_output(target, overwrite=False)
    check_output(target, overwrite=True)
    assert target.read_bytes() == b"old"  # checking never touches the file


@pytest.mark.parametrize("overwrite", [False, True])
def test_check_output_refuses_a_folder_even_when_overwriting(tmp_path, overwrite):
    folder = tmp_path / "out.mcap"
    folder.mkdir()
    with pytest.raises(InputError, match=r"out\.mcap: is a folder, not an output file"):
        check_output(folder, overwrite=overwrite)


@pytest.mark.parametrize("overwrite", [False, True])
def test_check_output_refuses_a_missing_parent_folder(tmp_path, overwrite):
    target = tmp_path / "no" / "out.mcap"
    with pytest.raises(InputError, match=r"no: output folder does not exist") as info:
        check_output(target, overwrite=overwrite)
    assert not isinstance(info.value, OutputExistsError)


def test_check_output_refuses_a_parent_that_is_a_file(tmp_path):
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(InputError, match="output folder does not exist"):
        check_output(tmp_path / "file" / "out.mcap", overwrite=True)


def test_atomic_file_is_checked_before_any_temporary_is_made(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        AtomicFile(target)  # overwrite is off by default
    with pytest.raises(OutputExistsError):
        AtomicFile(str(target), overwrite=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_atomic_file_with_overwrite_replaces_the_target_on_commit(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    f = AtomicFile(str(target), overwrite=True)
    assert f.path == target and f.tmp.parent == tmp_path and f.tmp.name.startswith(".out.bin.tmp-")
    f.file.write(b"new")
    assert target.read_bytes() == b"old"
    f.commit()
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]
