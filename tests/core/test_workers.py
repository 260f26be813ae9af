"""radiant._workers: tasks in worker processes that leave Ctrl-C to their parent and stop with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from radiant._workers import WorkerDied, run_in_workers

SCRIPT = '''
import os, sys, time
from radiant._workers import run_in_workers

def nap(s):
    # one write of the whole line: print's separate writes of "worker", " " and the pid from the two
    # workers interleaved on the shared pipe ("workerworker 15029")
    sys.stdout.write(f"worker {os.getpid()}\\n")
    sys.stdout.flush()
    time.sleep(s)
    return os.getpid()

if __name__ == "__main__":
    try:
        run_in_workers(nap, [60, 60, 60], 2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
'''


def nap(s: float) -> int:
    time.sleep(s)
    return os.getpid()


def echo_after(s: float) -> tuple[float, int]:
    time.sleep(s)
    return s, os.getpid()


def fail_on_odd(i: int) -> int:
    if i % 2:
        raise ValueError(f"task {i} failed")
    time.sleep(60 if i else 0)
    return i


def die(_: int) -> None:
    os._exit(3)


def alive(pid: int) -> bool:
    try:
        return "(Z" not in Path(f"/proc/{pid}/stat").read_text()  # (a zombie has ended)
    except OSError:
        return False


def wait_gone(pids: list[int], seconds: float = 10.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


@pytest.mark.parametrize("to_group", [True, False], ids=["ctrl-c-at-a-terminal", "sigint-to-the-parent"])
def test_an_interrupt_ends_the_workers_at_once_and_quietly(tmp_path: Path, to_group: bool) -> None:
    script = tmp_path / "tasks.py"
    script.write_text(SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stdout is not None
    workers = [int(proc.stdout.readline().split()[1]) for _ in range(2)]  # both in their tasks
    t0 = time.monotonic()
    if to_group:
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and err.strip() == "interrupted", err
    assert time.monotonic() - t0 < 20  # not the tasks' 60 s
    assert not wait_gone(workers)


def test_results_come_in_task_order_from_the_workers() -> None:
    """One worker takes the long first task while the other does the rest: they finish in the order
    1, 2, 3, 0, and the results still come in the tasks' order, from both workers."""
    tasks = [0.3, 0.0, 0.05, 0.1]
    out = run_in_workers(echo_after, tasks, 2)
    assert [s for s, _pid in out] == tasks
    pids = {pid for _s, pid in out}
    assert len(pids) == 2 and os.getpid() not in pids
    assert run_in_workers(nap, [], 2) == []


def test_a_task_s_error_is_raised_here_and_ends_the_other_workers() -> None:
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="task 1 failed"):
        run_in_workers(fail_on_odd, [2, 1], 2)  # task 2 would sleep 60 s
    assert time.monotonic() - t0 < 30


def test_a_worker_that_dies_is_an_error_naming_its_task() -> None:
    with pytest.raises(WorkerDied, match=r"exit code 3\) during task 0"):
        run_in_workers(die, [0], 1)
