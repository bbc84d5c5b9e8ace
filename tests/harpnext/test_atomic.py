"""One atomic-write mechanism: a target is whole or absent, no temporary file is left behind."""

import os

import pytest

from harpnext.atomic import (
    AtomicFile,
    atomic_write,
    remove_own_temps,
    stale_temps,
    temp_path_for,
    write_text_atomic,
)


def test_atomic_write_replaces_only_on_success(tmp_path):
    target = tmp_path / "sub" / "out.bin"
    with atomic_write(target) as fh:
        fh.write(b"first")
        assert not target.exists()
    assert target.read_bytes() == b"first"
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write(b"half")
        raise RuntimeError("crash")
    assert target.read_bytes() == b"first" and stale_temps(target) == []


def test_atomic_file_abort_and_text(tmp_path):
    target = tmp_path / "x.txt"
    f = AtomicFile(target)
    f.file.write(b"never")
    f.abort()
    f.abort()
    assert not target.exists() and stale_temps(target) == []
    write_text_atomic(target, "héllo\n")
    assert target.read_text(encoding="utf-8") == "héllo\n"


def test_remove_own_temps_takes_this_process_temporaries_only(tmp_path):
    target = tmp_path / "out.mcap"
    target.write_bytes(b"kept")
    mine_file, mine_dir = temp_path_for(target), temp_path_for(target)
    mine_file.write_bytes(b"half")
    mine_dir.mkdir()
    (mine_dir / "part").write_bytes(b"half")
    other = tmp_path / f".out.mcap.tmp-{os.getpid() + 1}-0badf00d"  # another writer's, still busy
    other.write_bytes(b"theirs")
    remove_own_temps(target)
    assert stale_temps(target) == [other] and target.read_bytes() == b"kept"


def test_an_interrupted_open_leaves_no_temporary(tmp_path, monkeypatch):
    import builtins

    real_open = builtins.open

    def open_then_interrupt(path, *args, **kw):
        real_open(path, *args, **kw).close()  # the file is made, then Ctrl-C before it is kept
        raise KeyboardInterrupt

    monkeypatch.setattr(builtins, "open", open_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        AtomicFile(tmp_path / "x.bin")
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
