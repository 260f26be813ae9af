"""Draw a command's figures in a second process that starts with the command.

Importing matplotlib and drawing a 100,000-camera plan costs about as much CPU as planning it
(0.6 s import, 0.6 s drawing, measured), all of it in one thread. A :class:`FigureWorker` forks
at the start of the command, imports matplotlib and warms its text rendering on the other core
while the command computes, then draws when :meth:`FigureWorker.draw` hands it the jobs (over a
pipe, in memory). Where ``fork`` is not available the jobs run in this process instead.

A job is a top-level function and its arguments. The worker runs the first job itself and forks
(already warm) a child for each other one, so a command's figures draw at once on the cores that
the command no longer needs: the 100k-camera ``radiant plan`` waited 0.5-0.65 s for ``plan.png``
and ``convergence.png`` one after the other. Exceptions come back as text and are raised here as
:class:`FigureError`, so a failed figure is never silent.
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
        jobs: tuple[Job, ...] | None = conn.recv()
    except EOFError:  # the command ended (or failed) without a job
        return
    if jobs is None:
        return
    conn.send(_run_at_once(jobs))


def _run_at_once(jobs: tuple[Job, ...]) -> str | None:
    """Run ``jobs[0]`` here and each other job in a forked child, at once; the failures' tracebacks
    (joined), or None."""
    children: list[tuple[int, int]] = []
    for fn, args in jobs[1:]:
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: run the job, report, and leave without the parent's exit handlers
            os.close(read_end)
            code = 0
            try:
                fn(*args)
            except BaseException:  # noqa: BLE001 - everything goes back to the command
                os.write(write_end, traceback.format_exc().encode())
                code = 1
            finally:
                os.close(write_end)
                os._exit(code)
        os.close(write_end)
        children.append((pid, read_end))
    errors: list[str] = []
    try:
        fn, args = jobs[0]
        fn(*args)
    except BaseException:  # noqa: BLE001
        errors.append(traceback.format_exc())
    for pid, read_end in children:
        with os.fdopen(read_end, "rb") as pipe:
            text = pipe.read().decode(errors="replace")
        _, status = os.waitpid(pid, 0)
        if text:
            errors.append(text)
        elif status != 0:
            errors.append(f"a figure process ended with wait status {status} and no traceback")
    return "\n".join(errors) if errors else None


class FigureWorker:
    """``with FigureWorker() as w: ...; w.draw((fn, args), (fn2, args2)); ...; w.wait()``."""

    def __init__(self) -> None:
        self._proc: Any = None
        self._conn: Connection | None = None
        self._local: tuple[Job, ...] | None = None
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

    def draw(self, *jobs: Job) -> None:
        """Hand the worker its jobs (it starts drawing them at once; :meth:`wait` for them)."""
        if self._sent:
            raise RuntimeError("a FigureWorker draws one batch of jobs")
        if not jobs:
            raise ValueError("FigureWorker.draw needs at least one job")
        self._sent = True
        if self._conn is None:
            self._local = jobs
            return
        self._conn.send(jobs)

    def wait(self) -> None:
        """Block until the jobs are drawn; FigureError if any failed."""
        if self._local is not None:
            jobs, self._local = self._local, None
            for fn, args in jobs:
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
