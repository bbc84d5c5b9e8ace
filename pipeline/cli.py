"""The ``harpnext`` command line: one typer app; each command group lives in ``pipeline/commands``.

Exit codes: 0 success, 1 bad input, 2 usage error (click's convention), 3 internal error.
Errors print one line; ``--debug`` (anywhere on the line, or HARPNEXT_DEBUG=1) shows the traceback.
"""

from __future__ import annotations

import os
import sys
import traceback

import typer

from harpnext.errors import HarpnextError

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
    if version:
        from harpnext.version import __version__

        typer.echo(f"harpnext {__version__}")
        raise typer.Exit(0)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or exc.__class__.__name__
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns (and exits with) the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("HARPNEXT_DEBUG") == "1"
    if "--debug" in args:
        args.remove("--debug")
        debug = True
    _register_commands()
    try:
        app(args=args, prog_name="harpnext")  # standalone: usage errors exit 2 through SystemExit
        code = EXIT_OK
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (EXIT_OK if exc.code is None else EXIT_INPUT)
    except HarpnextError as exc:
        if debug:
            traceback.print_exc()
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        code = EXIT_INPUT
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        code = 130
    except Exception as exc:  # noqa: BLE001 - the last resort: any bug becomes one line and exit 3
        if debug:
            traceback.print_exc()
        print(
            f"internal error: {exc.__class__.__name__}: {_one_line(exc)} "
            "(rerun with --debug for a traceback)",
            file=sys.stderr,
        )
        code = EXIT_INTERNAL
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
