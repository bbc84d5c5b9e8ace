"""Typed errors of the I/O side. Only ``pipeline.cli`` maps them to exit codes."""

from __future__ import annotations

from harpnext.errors import HarpnextError, InputError


class LogError(InputError):
    """A log that cannot be read: unsupported container or message type, or no LiDAR topic."""


class CorruptLogError(LogError):
    """A truncated or corrupt log. ``where`` says where reading broke."""

    def __init__(self, message: str, where: str | None = None, *, hint: str | None = None):
        super().__init__(message, hint=hint)
        self.where = where


class OutputExistsError(HarpnextError):
    """The output path exists and ``--overwrite`` was not given."""


__all__ = ["CorruptLogError", "HarpnextError", "InputError", "LogError", "OutputExistsError"]
