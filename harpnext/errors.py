"""Typed errors of the model library. Callers (the CLI) turn them into exit codes."""


class HarpnextError(Exception):
    """Base of every error caused by bad input rather than by a bug."""


class WeightsError(HarpnextError):
    """A weights file is missing, corrupt, of another preset, or does not fit the network."""


class InputError(HarpnextError):
    """Points, datasets or other input the library cannot use."""


class UnknownNameError(InputError, KeyError):
    """An unknown preset or label-set name (also a KeyError for library callers)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""
