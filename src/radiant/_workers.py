"""Tasks in worker processes that leave Ctrl-C to the process that started them, and stop with it.

A terminal sends Ctrl-C to the whole process group. A spawned worker then raised its own
KeyboardInterrupt and printed a traceback of its own under the command's one line (most often from
inside torch's import), and a stop of the parent alone (``kill -INT``, SIGTERM) waited for the
workers to finish their tasks before the command could end. :func:`run_in_workers` starts its workers with
SIGINT ignored and kills them when it ends by an exception.

Not a ``multiprocessing.Pool``: its workers share the task queue's lock, which an idle worker holds
while it waits, so a worker killed then would deadlock the pool's ``terminate()``; and ``terminate()``
itself sends SIGTERM, which pycolmap's glog handler turns into a stack dump in a worker that has
imported it. Here each worker has a pipe of its own, and is killed with SIGKILL.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


@contextmanager
def ctrl_c_left_to_this_process() -> Iterator[None]:
    """Processes started in the block ignore SIGINT (a disposition they inherit across exec, so from
    their first instruction). A SIGINT that reaches this process meanwhile waits, blocked, and is
    delivered when the block ends."""
    if threading.current_thread() is not threading.main_thread():  # (signal.signal: main thread only)
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


class WorkerDied(RuntimeError):
    """A worker process ended without answering (killed, out of memory, a crash in native code)."""


def _serve(conn: multiprocessing.connection.Connection, fn: Callable[[Any], Any],
           initializer: Callable[..., Any] | None, initargs: tuple[Any, ...]) -> None:
    """A worker: ``initializer(*initargs)``, then ``fn(task)`` for each ``(i, task)`` it is sent,
    answering ``(ok, i, result or exception)``, until it is sent None."""
    if initializer is not None:
        initializer(*initargs)
    while True:
        try:
            message = conn.recv()
        except EOFError:  # the parent has gone
            return
        if message is None:
            return
        i, task = message
        try:
            answer = (True, i, fn(task))
        except Exception as exc:  # noqa: BLE001 - the task's error goes to the caller
            answer = (False, i, exc)
        try:
            conn.send(answer)
        except Exception as exc:  # noqa: BLE001 - an answer that does not pickle
            conn.send((False, i, RuntimeError(f"{type(exc).__name__}: {exc} (sending task {i}'s answer)")))


def run_in_workers(fn: Callable[[T], R], tasks: Sequence[T], processes: int,
                   initializer: Callable[..., Any] | None = None, initargs: Sequence[Any] = ()) -> list[R]:
    """``[fn(t) for t in tasks]``, computed in at most ``processes`` spawned worker processes (not
    forked: a fork of a process whose torch and kernel thread pools have run can hang), each taking
    the next task in order when it is done; the results in task order. ``fn`` and ``initializer``
    must be importable (module-level) functions. The workers ignore SIGINT. A task's exception is
    raised here, as is an interrupt of this process; either kills the workers first (SIGKILL). Once
    every task is done the workers exit on their own, not waited for."""
    if not tasks:
        return []
    ctx = multiprocessing.get_context("spawn")
    n = max(1, min(int(processes), len(tasks)))
    procs, conns = [], []
    try:
        with ctrl_c_left_to_this_process():
            for _ in range(n):
                mine, theirs = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(theirs, fn, initializer, tuple(initargs)))
                proc.start()
                theirs.close()
                procs.append(proc)
                conns.append(mine)
        results: list[Any] = [None] * len(tasks)
        busy: dict[multiprocessing.connection.Connection, int] = {}
        following = 0

        def give(conn: multiprocessing.connection.Connection) -> None:
            """The next task to ``conn``'s worker, or None (it ends) when there is none."""
            nonlocal following
            if following < len(tasks):
                conn.send((following, tasks[following]))
                busy[conn] = following
                following += 1
            else:
                conn.send(None)

        for conn in conns:
            give(conn)
        while busy:
            for ready in multiprocessing.connection.wait(list(busy)):
                assert isinstance(ready, multiprocessing.connection.Connection)
                try:
                    ok, i, value = ready.recv()
                except EOFError:
                    proc = procs[conns.index(ready)]
                    proc.join(timeout=1.0)
                    raise WorkerDied(f"a worker process ended (exit code {proc.exitcode}) during task "
                                     f"{busy[ready]}") from None
                if not ok:
                    raise value
                results[i] = value
                del busy[ready]
                give(ready)
        return results
    except BaseException:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.join(timeout=5.0)
        raise
    finally:
        for conn in conns:
            conn.close()
