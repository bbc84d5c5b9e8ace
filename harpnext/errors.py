"""Typed errors of the model library. Callers (the CLI) turn them into exit codes."""

from __future__ import annotations


class HarpnextError(Exception):
    """Base of every error caused by bad input rather than by a bug.

    ``message`` says what is wrong; ``hint``, when given, says what the user can do about it (for
    example "rerun with --salvage ..."). ``str()`` joins the two, so a one-line report needs nothing
    else, and a caller that offers the remedy itself reads ``message`` alone.
    """

    def __init__(self, message: str = "", *args: object, hint: str | None = None) -> None:
        super().__init__(message, *args)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message}; {self.hint}" if self.hint else self.message


class WeightsError(HarpnextError):
    """A weights file is missing, corrupt, of another preset, or does not fit the network."""


class InputError(HarpnextError):
    """Points, datasets or other input the library cannot use."""


class UnknownNameError(InputError, KeyError):
    """An unknown preset or label-set name (also a KeyError for library callers)."""

    def __str__(self) -> str:
        return HarpnextError.__str__(self)


class RunExistsError(InputError):
    """A training run folder already holds a run (and resuming was not asked for)."""


class CompileError(HarpnextError):
    """``torch.compile`` could not build the network on this machine (no C++ compiler, no Triton)."""
