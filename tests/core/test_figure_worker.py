"""radiant.cli.figure_worker: a job drawn in the forked worker, its errors brought back."""

from __future__ import annotations

from pathlib import Path

import pytest

from radiant.cli.figure_worker import FigureError, FigureWorker


def write_text(path: Path, text: str) -> None:
    path.write_text(text)


def fail(message: str) -> None:
    raise ValueError(message)


def test_the_job_runs_in_the_worker(tmp_path: Path) -> None:
    with FigureWorker() as w:
        w.draw(write_text, tmp_path / "f.txt", "drawn")
        w.wait()
    assert (tmp_path / "f.txt").read_text() == "drawn"


def test_a_failed_job_raises_with_the_workers_traceback() -> None:
    with FigureWorker() as w:
        w.draw(fail, "no such figure")
        with pytest.raises(FigureError, match="no such figure"):
            w.wait()


def test_a_worker_without_a_job_exits_cleanly() -> None:
    with FigureWorker() as w:
        proc = w._proc  # the test looks at the process it started  # noqa: SLF001
    assert proc is None or proc.exitcode == 0


def test_one_job_per_worker() -> None:
    with FigureWorker() as w:
        w.draw(write_text, Path("/dev/null"), "")
        with pytest.raises(RuntimeError):
            w.draw(write_text, Path("/dev/null"), "")
        w.wait()
