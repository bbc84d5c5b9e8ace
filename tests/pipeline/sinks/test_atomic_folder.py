"""Atomic output folders: built hidden beside the target, renamed into place, nothing left on abort."""

from __future__ import annotations

import os

import pytest

from harpnext.errors import InputError
from pipeline.errors import OutputExistsError
from pipeline.sinks.atomic_folder import AtomicFolder, check_output_folder


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_check_output_folder_accepts_a_new_folder(tmp_path):
    check_output_folder(tmp_path / "out", overwrite=False)
    check_output_folder(tmp_path / "out", overwrite=True)


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_check_output_folder_refuses_an_existing_output_unless_overwriting(tmp_path, kind):
    target = tmp_path / "out"
    target.mkdir() if kind == "folder" else target.write_bytes(b"")
    with pytest.raises(OutputExistsError, match=r"out exists; pass --overwrite to replace it"):
        check_output_folder(target, overwrite=False)


def test_check_output_folder_overwrites_a_folder_but_never_a_file(tmp_path):
    (tmp_path / "dir").mkdir()
    check_output_folder(tmp_path / "dir", overwrite=True)
    (tmp_path / "file").write_bytes(b"x")
    with pytest.raises(InputError, match=r"file: is a file; this output format writes a folder") as info:
        check_output_folder(tmp_path / "file", overwrite=True)
    assert not isinstance(info.value, OutputExistsError)


@pytest.mark.parametrize("overwrite", [False, True])
def test_check_output_folder_refuses_a_missing_parent(tmp_path, overwrite):
    with pytest.raises(InputError, match=r"missing: output folder does not exist"):
        check_output_folder(tmp_path / "missing" / "out", overwrite=overwrite)


def test_folder_appears_only_on_commit(tmp_path):
    target = tmp_path / "out"
    folder = AtomicFolder(str(target))
    assert folder.path == target and not folder.done
    assert folder.tmp.is_dir() and folder.tmp.parent == tmp_path and folder.tmp.name.startswith(".out.tmp-")
    (folder.tmp / "a.label").write_bytes(b"1234")
    assert not target.exists()
    folder.commit()
    assert folder.done and (target / "a.label").read_bytes() == b"1234"
    assert _names(tmp_path) == ["out"]
    folder.abort()  # after commit: the committed folder stays
    assert (target / "a.label").read_bytes() == b"1234"


def test_commit_with_overwrite_replaces_the_old_folder_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.label").write_bytes(b"old")
    (target / "sub").mkdir()
    (target / "sub" / "deep.bin").write_bytes(b"deep")
    with pytest.raises(OutputExistsError):
        AtomicFolder(target)  # overwrite is off by default
    assert _names(tmp_path) == ["out"]
    folder = AtomicFolder(target, overwrite=True)
    (folder.tmp / "new.label").write_bytes(b"new")
    assert _names(target) == ["old.label", "sub"]  # untouched until commit
    folder.commit()
    assert _names(target) == ["new.label"]
    assert _names(tmp_path) == ["out"]  # the old folder is deleted, not left hidden beside it


def test_abort_removes_the_temporary_and_keeps_the_old_folder(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.label").write_bytes(b"old")
    folder = AtomicFolder(target, overwrite=True)
    (folder.tmp / "sub").mkdir()
    (folder.tmp / "sub" / "x.bin").write_bytes(b"x")
    folder.abort()
    assert folder.done
    assert _names(tmp_path) == ["out"] and _names(target) == ["old.label"]
    folder.abort()  # twice is harmless


def _failing_rmdir(*args, **kwargs):
    raise PermissionError("rmdir refused")


def test_commit_succeeds_when_the_replaced_folder_cannot_be_deleted(tmp_path, monkeypatch):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.label").write_bytes(b"old")
    folder = AtomicFolder(target, overwrite=True)
    (folder.tmp / "new.label").write_bytes(b"new")
    monkeypatch.setattr(os, "rmdir", _failing_rmdir)
    folder.commit()  # the new folder is in place: a leftover of the old one is not an error
    monkeypatch.undo()
    assert folder.done and _names(target) == ["new.label"]
    left = [n for n in _names(tmp_path) if n != "out"]
    assert len(left) == 1 and left[0].startswith(".out.tmp-")


def test_abort_never_raises_when_the_temporary_cannot_be_deleted(tmp_path, monkeypatch):
    folder = AtomicFolder(tmp_path / "out")
    monkeypatch.setattr(os, "rmdir", _failing_rmdir)
    folder.abort()  # runs on the error path: it must not hide the first error behind its own
    monkeypatch.undo()
    assert folder.done and not (tmp_path / "out").exists()


def test_a_failed_commit_puts_the_previous_output_back(tmp_path, monkeypatch):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.label").write_bytes(b"old")
    folder = AtomicFolder(target, overwrite=True)
    (folder.tmp / "new.label").write_bytes(b"new")
    real_replace = os.replace

    def replace(src, dst):  # the old folder moves aside, then the new one cannot move in
        if os.fspath(src) == os.fspath(folder.tmp):
            raise OSError("disk went away")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError, match="disk went away"):
        folder.commit()
    monkeypatch.undo()
    assert not folder.done
    assert (target / "old.label").read_bytes() == b"old"  # the previous output is where it was
    folder.abort()
    assert _names(tmp_path) == ["out"] and _names(target) == ["old.label"]
