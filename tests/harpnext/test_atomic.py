"""One atomic-write mechanism: a target is whole or absent, no temporary file is left behind."""

import pytest

from harpnext.atomic import AtomicFile, atomic_write, stale_temps, write_text_atomic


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
