"""Errors that cross layers: raised by the runtime, reported by the ``radiant`` command.

Kept free of heavy imports, so the command can name them without loading torch or Ray.
"""

from __future__ import annotations


class RunFailure(RuntimeError):
    """A run stopped because one of its roles failed (a device past its retries, an edge, the
    cloud). The work its roles finished is kept in the run folder; the message says which role
    failed and why, and the same command continues the run once the cause is fixed."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an interruption like Ctrl-C's (``radiant.cli`` installs the handler), so
    the same clean-ups run and the command ends with one line, not a crash report."""
