"""``harpnext export --help`` lists every export, the ``scans`` one that ``export LOG`` runs too."""

from __future__ import annotations

from pipeline.cli import main


def test_export_help_lists_the_scans_subcommand(capsys):
    assert main(["export", "--help"]) == 0
    out = capsys.readouterr().out
    commands = out.split("Commands:", 1)[1]
    assert "scans" in commands and "onnx" in commands
    assert "export LOG ..." in out.replace("\n", " ").replace("  ", " ")
