"""Errors the command line turns into one-line messages and documented exit codes.

Exit codes (also in README): 0 success, 1 internal error, 2 bad input or bad
configuration (nothing was opened or changed), 3 device error (a port or link could
not be opened at start-up).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_INPUT = 2
EXIT_DEVICE = 3


class GyrodError(Exception):
    """Base of every error gyrod reports to a user without a traceback."""

    exit_code = EXIT_INTERNAL


class InputError(GyrodError):
    """A log file or argument that gyrod cannot use.  ``str()`` is one line naming
    the file, the line (1-based, when known) and the problem."""

    exit_code = EXIT_INPUT

    def __init__(self, source: str, problem: str, line: int | None = None) -> None:
        self.source = source
        self.line = line
        self.problem = problem
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {problem}")


class ConfigError(GyrodError):
    """An invalid configuration key or value; the message names the key."""

    exit_code = EXIT_INPUT


class DeviceError(GyrodError):
    """A device or link that cannot be opened at start-up."""

    exit_code = EXIT_DEVICE
