"""radiant.cli.figure_worker: jobs drawn in the forked worker (and its children), their errors brought back."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from radiant.cli.figure_worker import FigureError, FigureWorker


def write_text(path: Path, text: str) -> None:
    path.write_text(text)


def fail(message: str) -> None:
    raise ValueError(message)


def write_pid(path: Path) -> None:
    path.write_text(str(os.getpid()))


def test_the_job_runs_in_the_worker(tmp_path: Path) -> None:
    with FigureWorker() as w:
        w.draw((write_text, (tmp_path / "f.txt", "drawn")))
        w.wait()
    assert (tmp_path / "f.txt").read_text() == "drawn"


def test_a_failed_job_raises_with_the_workers_traceback() -> None:
    with FigureWorker() as w:
        w.draw((fail, ("no such figure",)))
        with pytest.raises(FigureError, match="no such figure"):
            w.wait()


def test_a_worker_without_a_job_exits_cleanly() -> None:
    with FigureWorker() as w:
        proc = w._proc  # the test looks at the process it started  # noqa: SLF001
    assert proc is None or proc.exitcode == 0


def test_one_job_per_worker() -> None:
    with FigureWorker() as w:
        w.draw((write_text, (Path("/dev/null"), "")))
        with pytest.raises(RuntimeError):
            w.draw((write_text, (Path("/dev/null"), "")))
        w.wait()
    with FigureWorker() as w, pytest.raises(ValueError, match="at least one job"):
        w.draw()


def test_several_jobs_run_in_processes_of_their_own(tmp_path: Path) -> None:
    files = [tmp_path / f"job{i}.txt" for i in range(3)]
    with FigureWorker() as w:
        w.draw(*((write_pid, (f,)) for f in files))
        w.wait()
    pids = {int(f.read_text()) for f in files}
    assert os.getpid() not in pids
    assert len(pids) == (3 if os.name == "posix" else 1)


@pytest.mark.parametrize("failing", [0, 1])
def test_a_failure_in_any_of_several_jobs_is_raised(tmp_path: Path, failing: int) -> None:
    jobs = [(write_text, (tmp_path / "ok.txt", "drawn")), (write_text, (tmp_path / "ok2.txt", "drawn"))]
    jobs[failing] = (fail, (f"job {failing} broke",))
    with FigureWorker() as w:
        w.draw(*jobs)
        with pytest.raises(FigureError, match=f"job {failing} broke"):
            w.wait()
    assert (tmp_path / ("ok2.txt" if failing == 0 else "ok.txt")).read_text() == "drawn"
