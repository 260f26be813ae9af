"""Progress of the devices' training while a run waits for them.

Each device writes its step, its step count and its Gaussians to ``progress.json`` in its work
folder as it trains (:func:`write_device_progress`, about every twentieth of its steps); the driver
reads those files every ``every_s`` seconds and logs one line for all devices
(:class:`DeviceProgress`), so a run whose devices train for minutes says how far they are. The
files are read where the driver runs, so a run on a multi-node cluster (``--address``), whose
devices' folders are on their own machines, logs only each device's end, as before.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Mapping
from pathlib import Path

from radiant._atomic import write_json_atomic

FILENAME = "progress.json"
UPDATES = 20
"""How many times over its steps a device writes its progress (and at its last step)."""


def write_device_progress(folder: Path, step: int, total: int, gaussians: int) -> None:
    """Record that a device has done ``step`` of its ``total`` steps (``step`` counts from 1)."""
    write_json_atomic(folder / FILENAME, {"step": int(step), "total": int(total), "gaussians": int(gaussians)})


def should_write(step: int, total: int) -> bool:
    """Whether step ``step`` (from 1) of ``total`` is one at which :func:`write_device_progress` is called."""
    every = max(1, total // UPDATES)
    return step % every == 0 or step == total


def read_device_progress(folder: Path) -> tuple[int, int] | None:
    """(step, total) a device last recorded in ``folder``, or None (not started, or not readable here)."""
    try:
        doc = json.loads((folder / FILENAME).read_text())
        return int(doc["step"]), int(doc["total"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def finished_devices(folders: Mapping[str, Path]) -> set[str]:
    """The devices whose result file (``result.rdnt``) is newer than their progress file: finished
    in this run, or reused from an earlier one (a device training again rewrites its progress)."""
    out = set()
    for name, folder in folders.items():
        try:
            result = (folder / "result.rdnt").stat().st_mtime
        except OSError:
            continue
        try:
            if (folder / FILENAME).stat().st_mtime > result:
                continue
        except OSError:
            pass
        out.add(name)
    return out


def progress_line(folders: Mapping[str, Path], done: set[str]) -> str:
    """``devices: a 1,200/4,400 steps (27 %), b done, c not started`` for the devices of ``folders``."""
    parts = []
    for name, folder in folders.items():
        if name in done:
            parts.append(f"{name} done")
            continue
        seen = read_device_progress(folder)
        if seen is None:
            parts.append(f"{name} not started")
        else:
            step, total = seen
            parts.append(f"{name} {step:,}/{total:,} steps ({100 * step / max(total, 1):.0f} %)")
    return "devices: " + ", ".join(parts)


class DeviceProgress:
    """A thread that logs :func:`progress_line` every ``every_s`` seconds, when it changed, until
    :meth:`stop`; ``done()`` names the devices whose results are in."""

    def __init__(self, folders: Mapping[str, Path], log: Callable[[str], None],
                 done: Callable[[], set[str]], every_s: float = 30.0) -> None:
        self.folders = dict(folders)
        self.log = log
        self.done = done
        self.every_s = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="device-progress", daemon=True)
        self._last = ""

    def start(self) -> DeviceProgress:
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _loop(self) -> None:
        while not self._stop.wait(self.every_s):
            finished = self.done()
            if finished >= set(self.folders):
                return
            line = progress_line(self.folders, finished)
            if line != self._last:
                self._last = line
                self.log(line)
