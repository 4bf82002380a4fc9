"""The project's exit codes and user-error classes (the bottom of the library: imports nothing).

A ``UserError`` is the user's to fix: console scripts (`mrd.cli.run_cli`) print its one-line message and
exit with its ``exit_code``; anything else is a bug. docs/daemon.md documents the codes for operators.
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_FAILURE = 1          # internal error (a bug), or a replay whose outputs do not match the reference
EXIT_USAGE = 2            # bad command line, bad configuration, unusable input file
EXIT_UNAVAILABLE = 3      # the CAN bus (or another required device) cannot be opened
EXIT_LOG_INCOMPLETE = 4   # a daemon ran and controlled, but its log lost messages (disk full, I/O error)
EXIT_INTERRUPTED = 130    # SIGINT / Ctrl-C from a terminal


class UserError(Exception):
    """An error the user can fix; its message is one line saying what is wrong and what to do."""

    exit_code: int = EXIT_USAGE


class UsageError(UserError):
    """Bad command-line usage that argparse cannot detect by itself (e.g. conflicting options)."""


class InputError(UserError):
    """An input file that exists but cannot be used (not an MCAP, wrong schema, truncated header...)."""


class BusUnavailableError(UserError):
    """The bus or device cannot be opened (no vcan0, no permission, missing python-can backend).

    Subclass it for transport-specific errors (e.g. ``mrd.wire``'s BusOpenError) so that run_cli maps
    them to EXIT_UNAVAILABLE; under systemd the unit's Restart=on-failure retries these.
    """

    exit_code = EXIT_UNAVAILABLE
