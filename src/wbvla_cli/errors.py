"""User-facing errors.

Library code raises :class:`WbvlaError` (or a subclass) for anything a user can fix: a missing file,
a bad value, a run of the wrong stage. The CLI prints ``error: <message>`` on one line and exits
non-zero. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class WbvlaError(Exception):
    """An error caused by the user's input; its message is one line naming the problem."""

    exit_code = 2

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class ConfigError(WbvlaError):
    """A bad configuration value or file."""


class RunError(WbvlaError):
    """A run directory that cannot be created, resumed or used as an input."""


class RobotError(WbvlaError):
    """A robot that is unknown or whose model or spec is invalid."""
