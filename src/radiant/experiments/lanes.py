"""An experiment's heavy stages trained in parallel processes (``experiment paper --jobs N``).

What costs the time of ``experiment paper`` is independent work: the scalability step, the
centralized baseline and, per system, its hierarchy runs (radiant, even), the Fed3DGS-style fusion,
the merges and the epoch sweep. :func:`train_in_lanes` spreads these units round-robin over ``jobs``
spawned worker processes ("lanes"), each keeping its results in the experiment folder exactly as
the one-process run does (``experiments.kept``, the runtime's ``devices/``); the one-process pass
that follows (quality, latency, convergence, fusion, the report) then finds every stage kept and
only scores and draws. The results are those of one process; only the wall time changes.

Why processes, not threads per role: on a 2-core machine the native kernel gains only 1.16-1.6x
from its second thread (docs/render.md), so two one-thread processes train ~1.7x what one
two-thread process does. Each lane's roles get ``cores // jobs`` threads unless ``--threads`` says.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

from radiant._workers import run_in_workers
from radiant.errors import RunFailure
from radiant.experiments.scale import ExperimentSettings

Log = Callable[[str], None]
#: A unit of work: "scalability", "centralized" or a system name.
Unit = str


def lane_settings(settings: ExperimentSettings) -> ExperimentSettings:
    """The settings every lane and the pass after them run with: ``cores // jobs`` threads per role
    unless threads were asked (so the kept device runs match what the final pass would train)."""
    if settings.jobs <= 1 or settings.num_threads is not None:
        return settings
    return replace(settings, num_threads=max(1, (os.cpu_count() or 1) // settings.jobs))


def units_of(settings: ExperimentSettings) -> list[Unit]:
    """The independent units of ``experiment paper`` (the scalability step only at the scales it runs at)."""
    head = ["scalability"] if settings.scale.name in ("quick", "default") else []
    return [*head, "centralized", *settings.systems]


def assign(units: Sequence[Unit], jobs: int) -> list[list[Unit]]:
    """Round-robin, in order: with the default units (scalability, centralized, system1, system2) and
    two jobs, one lane gets the scalability step and System 1, the other the centralized model and
    System 2 (a system's runs are each of the other two units' size or more)."""
    lanes: list[list[Unit]] = [[] for _ in range(max(1, jobs))]
    for i, u in enumerate(units):
        lanes[i % len(lanes)].append(u)
    return [lane for lane in lanes if lane]


def run_lane(settings: ExperimentSettings, units: Sequence[Unit], name: str
             ) -> tuple[float, float, dict[str, dict[str, str]]]:
    """One lane (in its own process): train and keep ``units``; returns its wall and CPU seconds
    (the lane process's, all threads) and, by system, which of its runs it computed or found kept
    (``SystemRuns.stages``: the report's pass finds them all kept)."""
    from radiant.experiments.quality import SYSTEM_METHODS, centralized
    from radiant.experiments.scalability import run_for_paper
    from radiant.experiments.system_runs import SystemRuns
    from radiant.runtime.pipeline import print_log

    def log(message: str) -> None:
        print_log(f"{name}: {message}")

    t0, cpu0 = time.perf_counter(), time.process_time()
    # Every system's profile is calibrated first, while the other lanes calibrate or train too: a
    # profile measured beside a lighter neighbour than its runs will have predicts them too short
    # (System 2, calibrated beside the scalability step's small devices, ran 1.40x its prediction;
    # System 1, calibrated beside System 2's devices, 1.02x).
    systems = {u: SystemRuns(settings, u, log) for u in units if u not in ("scalability", "centralized")}
    for unit, runs in systems.items():
        log(f"{unit}: calibrating and planning, {time.perf_counter() - t0:.0f} s so far")
        runs.executor("radiant", trained=False)
    for unit in units:
        log(f"{unit}, {time.perf_counter() - t0:.0f} s so far")
        if unit == "scalability":
            run_for_paper(settings, log)
        elif unit == "centralized":
            centralized(settings, log)
        else:
            runs = systems[unit]
            runs.methods(SYSTEM_METHODS)  # a baseline that cannot run is reported by the final pass
            for epochs in settings.scale.fusion_epochs:
                runs.aggregate_epochs(epochs)
    stages = {u: dict(r.stages) for u, r in systems.items()}
    return time.perf_counter() - t0, time.process_time() - cpu0, stages


LaneOutcome = tuple[float, float, dict[str, dict[str, str]], str | None]


def lane_outcome(job: tuple[ExperimentSettings, Sequence[str], str]) -> LaneOutcome:
    """:func:`run_lane` of ``(settings, units, name)`` in a lane's process: its wall and CPU seconds
    and its runs, or its error in one line."""
    try:
        return (*run_lane(*job), None)
    except Exception as exc:  # noqa: BLE001 - every lane's error is reported together
        return 0.0, 0.0, {}, f"{type(exc).__name__}: {exc}"


def train_in_lanes(settings: ExperimentSettings, log: Log
                   ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, str]]]:
    """Run :func:`run_lane` for each lane of :func:`assign` at once; each lane's ``wall_s`` and
    ``cpu_s``, and by system which runs the lanes computed (``ran``) or found kept (``reused``).
    Any lane's failure is raised here, after the others have finished (their kept work stays kept)."""
    lanes = assign(units_of(settings), settings.jobs)
    if len(lanes) <= 1:
        return {}, {}
    settings = replace(lane_settings(settings), progress=False)  # interleaved bars help no one
    for i, units in enumerate(lanes):
        log(f"lane {i + 1}/{len(lanes)}: {', '.join(units)} ({settings.num_threads} thread(s) per role)")
    # spawned lanes that leave Ctrl-C to this process and stop with it (radiant._workers: a stop of
    # this process alone waited for the lanes to finish all their work); a lane reports its error as
    # its outcome, so the others finish theirs
    names = [f"lane {i + 1}" for i in range(len(lanes))]
    jobs = [(settings, units, name) for units, name in zip(lanes, names, strict=True)]
    outcomes = run_in_workers(lane_outcome, jobs, len(lanes))
    seconds: dict[str, dict[str, float]] = {}
    stages: dict[str, dict[str, str]] = {}
    errors: list[str] = []
    for name, (wall, cpu, ran, error) in zip(names, outcomes, strict=True):
        if error is None:
            seconds[name] = {"wall_s": wall, "cpu_s": cpu}
            for system, how in ran.items():
                stages.setdefault(system, {}).update(how)
        else:
            errors.append(f"{name}: {error}")
    if errors:
        raise RunFailure("experiment lanes failed: " + "; ".join(errors))  # one line, as with --jobs 1
    for name, t in seconds.items():
        log(f"{name}: done in {t['wall_s']:.0f} s ({t['cpu_s']:.0f} s CPU)")
    return seconds, stages
