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


# A Ctrl-C (or SIGTERM, as Terminated) raised while Python runs a finaliser -- the native render
# context's __del__ runs every training step -- is "unraisable": CPython prints "Exception ignored
# in ..." and carries on, and the command went on training (3 % of interrupts in a training loop,
# measured). The command's hook (``radiant.cli``) keeps such an interrupt here instead, and the long
# loops raise it at their next step.
_lost_interrupt: type[KeyboardInterrupt] | None = None


def keep_lost_interrupt(exc: KeyboardInterrupt) -> None:
    """Record an interrupt that a finaliser swallowed (see above)."""
    global _lost_interrupt
    _lost_interrupt = type(exc)


def raise_lost_interrupt() -> None:
    """Raise the interrupt a finaliser swallowed since the last call, if any (a global read per call:
    cheap enough for every training step)."""
    global _lost_interrupt
    if _lost_interrupt is not None:
        kind, _lost_interrupt = _lost_interrupt, None
        raise kind()
