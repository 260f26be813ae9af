"""The devices' progress while a run waits for them (radiant.runtime.progress)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from radiant.runtime.progress import (
    DeviceProgress,
    finished_devices,
    progress_line,
    read_device_progress,
    should_write,
    write_device_progress,
)


def test_a_device_writes_about_twenty_times_and_at_its_last_step() -> None:
    written = [s for s in range(1, 4401) if should_write(s, 4400)]
    assert len(written) == 20 and written[-1] == 4400 and written[0] == 220
    assert [s for s in range(1, 8) if should_write(s, 7)] == list(range(1, 8))  # fewer steps than updates
    assert [s for s in range(1, 51) if should_write(s, 50)][-1] == 50


def test_the_line_names_each_device_and_what_is_finished(tmp_path: Path) -> None:
    folders = {n: tmp_path / n for n in ("a", "b", "c", "d")}
    for f in folders.values():
        f.mkdir()
    write_device_progress(folders["a"], 1100, 4400, 5000)
    assert read_device_progress(folders["a"]) == (1100, 4400)
    write_device_progress(folders["b"], 50, 50, 10)
    (folders["b"] / "result.rdnt").write_bytes(b"x")  # written after its last progress
    (folders["d"] / "result.rdnt").write_bytes(b"x")  # reused: a result, no progress in this run
    (folders["c"] / "progress.json").write_text("{damaged")
    done = finished_devices(folders)
    assert done == {"b", "d"}
    assert progress_line(folders, done) == "devices: a 1,100/4,400 steps (25 %), b done, c not started, d done"
    # a device training again after a reused run rewrites its progress, newer than its old result
    later = time.time() + 5
    write_device_progress(folders["d"], 10, 100, 1)
    os.utime(folders["d"] / "progress.json", (later, later))
    assert finished_devices(folders) == {"b"}


def test_the_thread_logs_changes_and_ends_when_every_device_is_done(tmp_path: Path) -> None:
    folders = {"a": tmp_path / "a"}
    folders["a"].mkdir()
    lines: list[str] = []
    done: set[str] = set()
    progress = DeviceProgress(folders, lines.append, lambda: set(done), every_s=0.02).start()
    write_device_progress(folders["a"], 3, 10, 1)
    deadline = time.time() + 5
    while not lines and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)
    assert lines and lines[-1] == "devices: a 3/10 steps (30 %)" and len(set(lines)) == len(lines)  # no repeats
    done.add("a")
    deadline = time.time() + 5
    while progress.running and time.time() < deadline:
        time.sleep(0.01)
    assert not progress.running
    progress.stop()
