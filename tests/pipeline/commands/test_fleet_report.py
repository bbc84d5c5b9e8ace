"""``harpnext fleet``'s summary on stderr: each log not done on one line, its path said once."""

from __future__ import annotations

from types import SimpleNamespace

from pipeline.commands.fleet import _report


def test_a_quarantine_line_names_the_log_once(capsys):
    bad = SimpleNamespace(status="quarantined", input="/in/b.mcap", error="/in/b.mcap: truncated at byte 9")
    result = SimpleNamespace(not_done=[bad], total=1, report="r.json")
    _report(result, quiet=True)  # type: ignore[arg-type]
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "  quarantined: /in/b.mcap: truncated at byte 9"
