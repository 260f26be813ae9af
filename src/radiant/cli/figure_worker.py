"""Draw a command's figures in a second process that starts with the command.

Importing matplotlib and drawing a 100,000-camera plan costs about as much CPU as planning it
(0.6 s import, 0.6 s drawing, measured), all of it in one thread. A :class:`FigureWorker` forks
at the start of the command, imports matplotlib and warms its text rendering on the other core
while the command computes, then draws when :meth:`FigureWorker.draw` hands it the job (over a
pipe, in memory). Where ``fork`` is not available the job runs in this process instead.

The job is a top-level function and its arguments; its exceptions come back as text and are
raised here as :class:`FigureError`, so a failed figure is never silent.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

#: What a job is: a picklable top-level function and its positional arguments.
Job = tuple[Callable[..., None], tuple[Any, ...]]


class FigureError(RuntimeError):
    """A figure job failed in the worker (the message holds the worker's traceback)."""


def _warm_up() -> None:
    """Import matplotlib (Agg) and render some text once, so the job only draws."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    ax = fig.add_subplot()
    ax.set_title("warm-up")
    ax.set_ylabel(r"$\bar T$")
    fig.canvas.draw()


def _serve(conn: Connection) -> None:
    try:
        _warm_up()
    except Exception:  # noqa: BLE001 - reported with the job, which then fails the same way
        pass
    try:
        job: Job | None = conn.recv()
    except EOFError:  # the command ended (or failed) without a job
        return
    if job is None:
        return
    try:
        fn, args = job
        fn(*args)
        conn.send(None)
    except BaseException:  # noqa: BLE001 - everything goes back to the command
        conn.send(traceback.format_exc())


class FigureWorker:
    """``with FigureWorker() as w: ...; w.draw(fn, *args); ...; w.wait()``."""

    def __init__(self) -> None:
        self._proc: Any = None
        self._conn: Connection | None = None
        self._local: Job | None = None
        self._sent = False

    def __enter__(self) -> FigureWorker:
        if "fork" in multiprocessing.get_all_start_methods() and os.name == "posix":
            ctx = multiprocessing.get_context("fork")
            ours, theirs = ctx.Pipe()
            self._proc = ctx.Process(target=_serve, args=(theirs,), daemon=True, name="radiant-figures")
            self._proc.start()
            theirs.close()
            self._conn = ours
        return self

    def draw(self, fn: Callable[..., None], *args: Any) -> None:
        """Hand the worker its one job (it starts drawing at once; :meth:`wait` for it)."""
        if self._sent:
            raise RuntimeError("a FigureWorker draws one job")
        self._sent = True
        if self._conn is None:
            self._local = (fn, args)
            return
        self._conn.send((fn, args))

    def wait(self) -> None:
        """Block until the job is drawn; FigureError if it failed."""
        if self._local is not None:
            fn, args = self._local
            self._local = None
            fn(*args)
            return
        if self._conn is None or not self._sent:
            return
        try:
            error = self._conn.recv()
        except EOFError:
            error = f"the figure process ended without an answer (exit code {self._proc.exitcode})"
        self._close()
        if error is not None:
            raise FigureError(error)

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._proc = None

    def __exit__(self, *exc: object) -> None:
        if self._conn is not None and not self._sent:
            try:
                self._conn.send(None)  # no job: let the worker go
            except OSError:
                pass
        self._close()
