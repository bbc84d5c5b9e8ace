"""Options declared once as a dataclass: how typer sees them, and what the command receives."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import pytest
import typer
from typer.testing import CliRunner

from pipeline.commands.option_group import shared_fields, takes_options
from pipeline.commands.options import LabelFlags
from pipeline.label import LabelOptions


@dataclass(frozen=True)
class Flags:
    size: Annotated[int, typer.Option("--size", help="A size.")] = 3
    names: Annotated[list[str], typer.Option("--name", help="Repeatable.")] = dataclasses.field(
        default_factory=list
    )


def _app(command) -> typer.Typer:
    app = typer.Typer()
    app.command("cmd")(command)
    app.command("other")(lambda: None)  # two commands: the first is named, not the app itself
    return app


def test_fields_become_options_and_arrive_as_one_object():
    seen = []

    @takes_options()
    def cmd(path: Annotated[Path, typer.Argument()], flags: Flags, loud: bool = False) -> None:
        seen.append((path, flags, loud))

    result = CliRunner().invoke(
        _app(cmd), ["cmd", "x", "--size", "5", "--name", "a", "--name", "b", "--loud"]
    )
    assert result.exit_code == 0, result.output
    assert seen == [(Path("x"), Flags(size=5, names=["a", "b"]), True)]
    help_text = CliRunner().invoke(_app(cmd), ["cmd", "--help"]).output
    assert help_text.index("--size") < help_text.index("--name") < help_text.index("--loud")


def _cmd(flags: Flags, loud: bool = False) -> None:
    pass


def test_order_places_every_option_and_must_name_them_all():
    cmd = takes_options(order=("loud", "names", "size"))(_cmd)
    help_text = CliRunner().invoke(_app(cmd), ["cmd", "--help"]).output
    assert help_text.index("--loud") < help_text.index("--name") < help_text.index("--size")
    with pytest.raises(TypeError, match="size"):
        takes_options(order=("loud", "names"))(_cmd)


def test_shared_fields_takes_only_the_names_both_have():
    assert shared_fields(Flags(size=2), LabelOptions) == {}
    assert shared_fields(LabelFlags(device="cpu"), LabelOptions)["device"] == "cpu"


def test_label_flags_are_label_options_fields():
    opts = LabelFlags(topics=["/a"], low_score_threshold=0.25).label_options(
        input=Path("i"), output=Path("o")
    )
    assert opts.topics == ("/a",) and opts.low_score_threshold == 0.25 and opts.quiet is False


def test_label_and_fleet_share_the_job_options():
    from pipeline.cli import _command

    group = _command()
    label = {p.name: p for p in group.commands["label"].params}
    fleet = {p.name: p for p in group.commands["fleet"].params}
    for f in dataclasses.fields(LabelFlags):
        a, b = label[f.name], fleet[f.name]
        assert (a.opts, a.secondary_opts) == (b.opts, b.secondary_opts), f.name
        assert (a.help, a.default) == (b.help, b.default), f.name


def test_one_default_per_option_across_commands():
    """An option two commands take has one default: --bad-messages fail in label and fleet (a scan is
    left unlabelled only when asked), --precision auto in label and evaluate (scores at the
    precision the labels are made at)."""
    from pipeline.cli import _command

    group = _command()
    params = {name: {p.name: p for p in cmd.params} for name, cmd in group.commands.items()}
    assert params["label"]["bad_messages"].default == params["fleet"]["bad_messages"].default == "fail"
    assert params["label"]["precision"].default == params["evaluate"]["precision"].default == "auto"
    assert "auto" in (params["evaluate"]["precision"].help or "")
