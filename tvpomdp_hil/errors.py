"""One small error hierarchy for the whole project.

Every error a user can cause (a bad file, a bad flag, a refused command) is a subclass of
:class:`TvpomdpError`, so the CLI can print a one-line message instead of a traceback.
"""

from __future__ import annotations


class TvpomdpError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(TvpomdpError, ValueError):
    """A configuration file or value is invalid; the message names the file, key and value."""

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None) -> None:
        self.source = source
        self.key = key
        where = ""
        if source:
            where += f"{source}: "
        if key:
            where += f"{key}: "
        super().__init__(where + message)


class LinkError(TvpomdpError):
    """A MAVLink link could not be opened or was lost."""


class WaitTimeout(TvpomdpError):
    """An expected message or state did not arrive in time."""


class CommandRefused(TvpomdpError):
    """The autopilot refused a command; carries the MAV_RESULT and any STATUSTEXT that came with it."""

    def __init__(self, command: str, result: int, result_name: str = "", statustext: str = "") -> None:
        self.command = command
        self.result = result
        self.result_name = result_name
        self.statustext = statustext
        msg = f"{command} refused: {result_name or result}"
        if statustext:
            msg += f" ({statustext})"
        super().__init__(msg)


class LogError(TvpomdpError):
    """A log file is missing, unreadable or not an MCAP log of this project."""
