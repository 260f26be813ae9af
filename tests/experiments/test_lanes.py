"""`experiment paper --jobs N`: the heavy stages trained in parallel processes, then one pass that
finds every one of them kept."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from radiant.experiments import lanes
from radiant.experiments.scale import DEFAULT_SCALE, QUICK_SCALE, ExperimentScale, ExperimentSettings

TINY_SCALE = ExperimentScale("tiny", downscale=1.0, steps_per_image=4, steps_scaler=1.0, epochs=1,
                             centralized_steps=40, centralized_schedule="short", fusion_epochs=(0, 1))


def test_units_are_spread_round_robin_and_the_scalability_step_only_where_it_runs(tmp_path: Path) -> None:
    s = ExperimentSettings(scene=tmp_path, out=tmp_path, scale=DEFAULT_SCALE, systems=("system1", "system2"))
    assert lanes.units_of(s) == ["scalability", "centralized", "system1", "system2"]
    assert lanes.assign(lanes.units_of(s), 2) == [["scalability", "system1"], ["centralized", "system2"]]
    assert lanes.assign(lanes.units_of(s), 1) == [["scalability", "centralized", "system1", "system2"]]
    assert lanes.assign(["centralized", "tiny"], 4) == [["centralized"], ["tiny"]]  # no empty lane
    assert lanes.units_of(replace(s, scale=QUICK_SCALE))[0] == "scalability"
    assert lanes.units_of(replace(s, scale=TINY_SCALE)) == ["centralized", "system1", "system2"]


def test_lane_threads_divide_the_cores_unless_asked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    s = ExperimentSettings(scene=tmp_path, out=tmp_path, scale=TINY_SCALE, jobs=2)
    assert lanes.lane_settings(s).num_threads == 2
    assert lanes.lane_settings(replace(s, num_threads=3)).num_threads == 3
    assert lanes.lane_settings(replace(s, jobs=1)).num_threads is None


@pytest.mark.slow
def test_paper_in_two_lanes_trains_everything_before_its_one_process_pass(
        tmp_path: Path, tiny_scene: Path, tiny_system: Path) -> None:
    from radiant.experiments.paper import run_paper

    settings = ExperimentSettings(scene=tiny_scene, out=tmp_path / "out", scale=TINY_SCALE,
                                  systems=(str(tiny_system),), with_lpips=False, progress=False,
                                  profile="assumed", jobs=2)
    log: list[str] = []
    # The lanes' own lines go to their stderr, which the spawned processes share with this one. Into
    # a file opened for appending: pytest's capture file is not, and two lanes' first lines, written
    # at the same moment through the one shared offset, could overwrite each other (a CI run lost
    # lane 2's first line so).
    err_path = tmp_path / "stderr.txt"
    fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    saved = os.dup(2)
    os.dup2(fd, 2)
    try:
        paper = run_paper(settings, log.append)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(fd)
    assert any(line.startswith("lane 1/2: centralized") for line in log), log
    assert any(line.startswith(f"lane 2/2: {tiny_system}") for line in log), log
    # the system lane's first step is its calibration and plan, before any of its runs
    lane2 = [line.removeprefix("[radiant] ") for line in err_path.read_text().splitlines()
             if line.startswith("[radiant] lane 2: ")]
    assert lane2 and lane2[0].startswith(f"lane 2: {tiny_system}: calibrating and planning"), lane2
    assert set(paper["lanes_s"]) == {"lane 1", "lane 2"}
    assert all(t["wall_s"] > 0 and t["cpu_s"] > 0 for t in paper["lanes_s"].values())
    assert paper["process_cpu_s"] >= sum(t["cpu_s"] for t in paper["lanes_s"].values())
    # the pass after the lanes trained nothing: only the centralized model's scoring on the system's
    # views (cheap, and it needs both lanes' results) runs there
    ran = [line for line in log if line.endswith(": running")]
    assert ran == ["tiny centralized-scored: running"], ran
    assert {r["method"] for r in paper["quality"]["rows"]} >= {"centralized", "radiant", "even", "fed3dgs"}
    assert paper["settings"]["jobs"] == 2 and paper["settings"]["threads"] == max(1, (os.cpu_count() or 1) // 2)


def test_the_default_scale_trains_devices_as_radiant_run_does() -> None:
    """The paper experiments' devices train as `radiant run`'s by default (issue 17: "radiant run and
    the experiments use the same device settings"), at a size where System 2's smallest device on
    the default scene (9 of 175 images) trains about the 2,000 steps issue 17 sets."""
    from radiant.runtime.config import RunConfig

    run = RunConfig(scene=Path("s"), system=Path("y"), out=Path("o"))
    assert DEFAULT_SCALE.steps_per_image == run.steps_per_image and DEFAULT_SCALE.steps_scaler == run.steps_scaler
    assert DEFAULT_SCALE.device_steps_per_image() * 9 >= 1_980
