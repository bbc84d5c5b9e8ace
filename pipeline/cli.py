"""The ``harpnext`` command line: one typer app; each command group lives in ``pipeline/commands``.

Exit codes: 0 success, 1 bad input, 2 usage error (click's convention), 3 internal error.
Errors print one line; ``--debug`` (anywhere on the line, or HARPNEXT_DEBUG=1) shows the traceback.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Iterator

import typer
from typer.core import TyperGroup, TyperOption

from harpnext.errors import HarpnextError
from pipeline.object_store import setup_error

app = typer.Typer(
    name="harpnext",
    help="Label every point of LiDAR logs with HARP-NeXt; convert, simulate, train, evaluate, benchmark.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)

EXIT_OK, EXIT_INPUT, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3
EXIT_INTERRUPTED = 130


_registered = False


def _register_commands() -> None:
    global _registered
    if _registered:
        return
    _registered = True
    import importlib
    import pkgutil

    import pipeline.commands as commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"pipeline.commands.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(app)


@app.callback(invoke_without_command=True)
def _root(
    version: bool = typer.Option(False, "--version", help="Print the version and exit."),
) -> None:
    """harpnext: label LiDAR logs with HARP-NeXt. Add --debug to any command for a traceback on error."""
    from harpnext.inference.allocator import retain_freed_memory

    retain_freed_memory()  # every command that runs the network reuses its freed buffers (allocator.py)
    if version:
        from harpnext.version import __version__

        typer.echo(f"harpnext {__version__}")
        raise typer.Exit(0)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or exc.__class__.__name__
    return " ".join(text.split())


def _debug_option() -> TyperOption:
    """A typer ``--debug`` flag (built through typer's public API so it fits typer's click)."""
    probe = typer.Typer()

    @probe.command()
    def _probe(
        debug: bool = typer.Option(False, "--debug", help="On error, print the traceback too."),
    ) -> None:
        pass

    option = typer.main.get_command(probe).params[0]
    if not isinstance(option, TyperOption):
        raise TypeError(f"typer built {type(option).__name__} for --debug, not a TyperOption")
    option.expose_value = False
    return option


def _command() -> TyperGroup:
    """The click command of the app, with ``--debug`` listed in the help of every command.

    ``main`` takes ``--debug`` off the command line before click parses it, so the option is
    documentation only (``expose_value=False``); it is declared so that every ``--help`` shows it.
    """
    _register_commands()
    group = typer.main.get_command(app)
    if not isinstance(group, TyperGroup):
        raise TypeError(f"typer built {type(group).__name__} for the app, not a TyperGroup")
    debug = _debug_option()
    todo = [group]
    while todo:
        cmd = todo.pop()
        todo.extend(getattr(cmd, "commands", {}).values())
        if not any(p.name == "debug" for p in cmd.params):
            cmd.params.append(debug)
    return group


def _chain(exc: BaseException) -> Iterator[BaseException]:
    """``exc`` and the exceptions it was raised from or while handling."""
    seen: BaseException | None = exc
    while seen is not None:
        yield seen
        seen = seen.__cause__ or seen.__context__


def _ctrl_c_inside(exc: BaseException) -> bool:
    """Whether ``exc`` is another exception wrapped around a Ctrl-C."""
    return any(isinstance(e, KeyboardInterrupt) for e in _chain(exc))


def _interrupted_line(exc: BaseException) -> str:
    """What Ctrl-C left: a command's own account (a KeyboardInterrupt with a message, e.g. a fleet's
    kept and redone logs) found along the exception's chain, else "nothing written"."""
    for seen in _chain(exc):
        if isinstance(seen, KeyboardInterrupt) and seen.args:
            return str(seen)
    return "interrupted; nothing written"


def _report_unexpected(exc: Exception) -> int:
    """One line for an exception that is not ours: an object store left unconfigured is bad input
    (exit 1); anything else is a bug (exit 3)."""
    setup = setup_error(exc)
    if setup is not None:
        print(f"error: {_one_line(setup)}", file=sys.stderr)
        return EXIT_INPUT
    print(
        f"internal error: {exc.__class__.__name__}: {_one_line(exc)} (rerun with --debug for a traceback)",
        file=sys.stderr,
    )
    return EXIT_INTERNAL


def _forget_caught_interrupt() -> None:
    """Let a ``python -m pipeline`` run exit 130 after Ctrl-C, not die by SIGINT (-2).

    CPython 3.11 marks a KeyboardInterrupt that ends code run from a string (``exec``, which
    dataclasses and namedtuples use to build their methods, e.g. in a lazy import) as uncaught,
    even when it is caught later, and ``python -m`` then kills itself with SIGINT at exit. Every
    string ``exec`` starts by clearing that mark.
    """
    exec("")  # an empty string, run only for that side effect


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns (and exits with) the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("HARPNEXT_DEBUG") == "1"
    if "--debug" in args:
        args.remove("--debug")
        debug = True
    _register_commands()
    try:
        # standalone: usage errors exit 2 and Ctrl-C exits 130 (typer's Exit(130)) through SystemExit
        _command()(args=args, prog_name="harpnext")
        code = EXIT_OK
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (EXIT_OK if exc.code is None else EXIT_INPUT)
        if code == EXIT_INTERRUPTED:  # typer turns Ctrl-C into Exit(130); outputs are atomic
            print(_interrupted_line(exc), file=sys.stderr)
    except HarpnextError as exc:
        if debug:
            traceback.print_exc()
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        code = EXIT_INPUT
    except KeyboardInterrupt as exc:
        print(_interrupted_line(exc), file=sys.stderr)  # outputs are atomic: none was moved in
        code = EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - a bug: say so in one line (exit 3), never a traceback
        if _ctrl_c_inside(exc):  # e.g. Python 3.11 wraps one that hit a class being built (__set_name__)
            print(_interrupted_line(exc), file=sys.stderr)
            code = EXIT_INTERRUPTED
        else:
            if debug:
                traceback.print_exc()
            code = _report_unexpected(exc)
    if code == EXIT_INTERRUPTED:
        _forget_caught_interrupt()
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
