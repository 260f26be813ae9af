"""What `radiant run` refuses before any work, how it stops, and what a resumed device reports."""

from __future__ import annotations

import json
import pickle
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest

from radiant.runtime.executor import LocalExecutor, RunConfig

FEW_STEPS = dict(iters=30, steps_scaler=1.0, train_overrides={"densify_start": 10, "densify_every": 10,
                                                              "densify_stop": 20, "sh_increase_every": 10})


def config(scene: Path, system: Path, out: Path, **kw) -> RunConfig:
    return RunConfig(scene=scene, system=system, out=out, with_lpips=False, progress=False, num_threads=1,
                     sfm_overrides={"fallback_points": 400, "max_features": 512},
                     **{"epochs": 1, "profile": "assumed", "executor": "local", **FEW_STEPS, **kw})


def _no_test_views(scene: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    (copy / "split.json").write_text(json.dumps({"test": []}))
    return copy


@pytest.mark.parametrize("case", ["no test views", "downscale", "images root"])
def test_inputs_a_run_cannot_use_are_refused_before_any_device_trains(
        case: str, tiny_scene: Path, tiny_system: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from radiant.runtime.roles import Device

    def no_training(*a, **k):
        raise AssertionError("a device trained")

    monkeypatch.setattr(Device, "run", no_training)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    scene, kw, match = tiny_scene, {}, ""
    if case == "no test views":
        scene, match = _no_test_views(tiny_scene, tmp_path), "no test views"
    elif case == "downscale":  # 48x36 at 1/4: 12x9, under the SSIM window
        kw, match = {"downscale": 4.0}, r"at --downscale 4 image .* is 12x9 px.*at least 11x11"
    else:
        kw, match = {"image_roots": {"ea-d0": tmp_path / "nowhere"}}, r"--images-root ea-d0=.*nowhere: no such folder"
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match):
        LocalExecutor(config(scene, tiny_system, out, **kw), log=lambda m: None).run()
    assert not out.exists()  # nothing written, not even the folder


def test_the_gsplat_backend_is_no_backend_of_the_hierarchy(tiny_scene: Path, tiny_system: Path,
                                                            tmp_path: Path) -> None:
    """The roles' fusions retrain on the CPU and their emulated times are CPU times: `radiant run
    --backend gsplat` is refused in one line (it failed at the first device's or edge's step)."""
    with pytest.raises(ValueError, match=r"--backend gsplat: the hierarchy's roles train and fuse on the CPU"):
        config(tiny_scene, tiny_system, tmp_path / "run", backend="gsplat")
    assert not (tmp_path / "run").exists()


def test_a_rerun_replaces_the_earlier_results_and_keeps_the_roles_work(tiny_system: Path, tmp_path: Path) -> None:
    from radiant.runtime.runner import LocalRunner

    out = tmp_path / "run"
    (out / "edge_models").mkdir(parents=True)
    for name in ("global.ply", "metrics.json", "report.md", "edge_models/old-edge.ply"):
        (out / name).write_text("from the run before")
    (out / "devices" / "d0").mkdir(parents=True)
    (out / "devices" / "d0" / "result.rdnt").write_text("finished work")
    logs: list[str] = []
    from radiant.runtime.pipeline import Pipeline

    Pipeline(config(tmp_path, tiny_system, out), LocalRunner(), log=logs.append).clear_results(out)
    assert sorted(p.name for p in out.iterdir()) == ["devices"]
    assert (out / "devices" / "d0" / "result.rdnt").read_text() == "finished work"
    assert any("replaced the results of the run there before" in m and "global.ply" in m for m in logs)


@pytest.mark.slow
def test_a_resumed_device_reports_the_compute_of_its_whole_training(
        tiny_scene: Path, tiny_system: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Interrupted after its checkpoint at step 10 and resumed, a device's CPU time (and so its emulated
    time) counts the SfM and the steps before the checkpoint too, as the uninterrupted run's does.

    The CPU clock is a virtual one, so the check is exact rather than a comparison of two timings:
    it stands still but for 1 s per training step and 1,000 s per SfM run."""
    import time

    import radiant.runtime.roles.device as device_role
    import radiant.sfm
    from radiant.errors import RunFailure
    from radiant.runtime import store
    from radiant.runtime.messages import DeviceResult

    clock = [0.0]
    monkeypatch.setattr(time, "process_time", lambda: clock[0])
    sfm = radiant.sfm.initialize_points

    def costly_sfm(*args, **kw):
        clock[0] += 1000.0
        return sfm(*args, **kw)

    monkeypatch.setattr(radiant.sfm, "initialize_points", costly_sfm)
    stopped = [False]

    class Stop(Exception):
        pass

    def ticking(kind, name, workdir, at_step):
        def hook(step: int) -> None:
            clock[0] += 1.0
            if stopping and name == "ea-d0" and step >= 15 and not stopped[0]:
                stopped[0] = True
                raise Stop("stopped at step 15")
        return hook

    monkeypatch.setattr(device_role, "fault_hook", ticking)
    stopping = False
    clean = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "clean", checkpoint_every=10),
                          log=lambda m: None).run()
    out = tmp_path / "run"
    stopping = True
    with pytest.raises(RunFailure, match="device ea-d0 failed: .*stopped at step 15.*same command again"):
        LocalExecutor(config(tiny_scene, tiny_system, out, checkpoint_every=10), log=lambda m: None).run()
    resumed = LocalExecutor(config(tiny_scene, tiny_system, out, checkpoint_every=10), log=lambda m: None).run()
    assert resumed["latency"]["devices"]["ea-d0"]["resumed_from_step"] == 10
    for field in ("init_method", "points", "verified_pairs", "sfm_long_side"):  # its SfM, as the clean run's
        assert resumed["latency"]["devices"]["ea-d0"][field] == clean["latency"]["devices"]["ea-d0"][field], field
    # the device's own CPU figure, from which the latency's emulated times are made (there it is
    # capped by the wall time, which this virtual clock does not move)
    kept = [store.load_message(run / "devices" / "ea-d0" / "result.rdnt", DeviceResult) for run in (out, tmp_path / "clean")]
    assert kept[0] is not None and kept[1] is not None
    cpu, ref = kept[0].cpu_s, kept[1].cpu_s
    steps = clean["latency"]["devices"]["ea-d0"]["steps"]
    assert ref == 1000.0 + steps  # the clock ran: one SfM and every step
    # the checkpoint of step 10 is written before that step's progress tick, so one tick of the
    # interrupted attempt is in neither. Before the fix this read the resumed attempt's
    # steps alone (20)
    assert cpu == ref - 1.0


def test_errors_a_device_raises_reach_the_driver_as_themselves() -> None:
    from radiant.data.errors import SceneError
    from radiant.gaussians.ply import PlyFormatError

    for err in (SceneError("a/b.jpg", "not a readable image", line=3), PlyFormatError("m.ply", "truncated")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and back.path == err.path
    assert pickle.loads(pickle.dumps(SceneError("x", "y", line=7))).line == 7


def test_an_address_with_no_cluster_behind_it_is_an_error_at_once() -> None:
    from radiant.runtime.cluster import ClusterUnreachable, probe_head

    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(ClusterUnreachable, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
            probe_head(f"127.0.0.1:{port}", timeout=2.0)
    with pytest.raises(ClusterUnreachable, match="expected HOST:PORT"):
        probe_head("127.0.0.1:port")
    for bad in ("127.0.0.1:0", "localhost:99999"):  # were "no Ray cluster answers" after a connection try
        with pytest.raises(ClusterUnreachable, match=r"a port is 1\.\.65535"):
            probe_head(bad)
    with pytest.raises(ClusterUnreachable, match="--address is empty"):
        probe_head(" ")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        probe_head(f"127.0.0.1:{s.getsockname()[1]}")  # something answers: Ray takes it from there
    probe_head("auto")


def test_up_of_a_single_flight_line_is_not_a_tilted_plane() -> None:
    from radiant.data.ground import estimate_up

    rng = np.random.default_rng(0)
    x = np.linspace(0.0, 300.0, 40)
    centres = np.stack([x, rng.normal(0, 3.0, 40), 50.0 + rng.normal(0, 2.0, 40)], 1)  # drift either way
    down = np.array([0.0, 0.2, -1.0])  # a little oblique, looking down
    forwards = np.tile(down / np.linalg.norm(down), (40, 1))
    up = estimate_up(centres, forwards)
    assert abs(up @ [1.0, 0.0, 0.0]) < 0.01  # square to the (fitted) line
    assert up @ [0.0, 0.0, 1.0] > 0.97  # against the view, not the fitted plane's normal
    np.testing.assert_allclose(estimate_up(centres), [0.0, 0.0, 1.0])
    # six photos of one short line, drifting sideways and a little up with it: a plane through the
    # line fits them (singular values 16.7, 0.64, 0.17) with its normal 18 degrees off vertical
    x = np.linspace(0.0, 20.0, 6)
    y = np.array([0.0, 0.35, -0.25, 0.3, -0.35, 0.05])
    short = np.stack([x, y, 40 + np.array([0.25, -0.1, 0.1, -0.25, 0.2, -0.05]) + 0.9 * y], 1)
    nadir = np.tile([0.0, 0.0, -1.0], (6, 1))
    assert estimate_up(short, nadir) @ [0.0, 0.0, 1.0] > 0.999  # (square to the fitted line: within 1 degree)


def test_a_kept_initialisation_comes_back_as_it_was_with_its_cpu_time(tmp_path: Path) -> None:
    """A restarted device reads its SfM back from the run folder (the role's CPU record beside it)."""
    from radiant.runtime import store
    from radiant.sfm.result import InitResult

    calls: list[int] = []

    def sfm(cameras: list, images: list, **kw) -> InitResult:
        calls.append(1)
        sum(i * i for i in range(200_000))  # some CPU time
        return InitResult(points=np.ones((5, 3), np.float32), colors=np.zeros((5, 3), np.uint8), seconds=0.25,
                          method="sfm", message="ok", n_images=2, n_verified_pairs=1)

    from types import SimpleNamespace

    path = tmp_path / "init-key.npz"
    cams = [SimpleNamespace(width=768, height=512), SimpleNamespace(width=512, height=768)]
    first = store.cached_initializer(path, sfm)(cams, [])
    again = store.cached_initializer(path, sfm)(cams, [])
    assert calls == [1] and isinstance(again, InitResult)
    assert again.seconds == first.seconds and again.method == "sfm" and again.n_images == 2
    np.testing.assert_array_equal(again.points, first.points)
    kept = store.kept_init(path)
    # the call's wall time, as the device's init stage timed it (the result keeps SfM's own 0.25 s)
    assert kept is not None and kept.points == 5 and 0 < kept.seconds < 0.25 and again.seconds == 0.25
    assert kept.verified_pairs == 1 and kept.long_side == 768  # what a resumed device reports of its SfM
    assert kept.cpu_seconds is not None and kept.cpu_seconds > 0


def test_run_refuses_to_write_into_somebody_elses_folder(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from radiant.cli import main

    foreign = tmp_path / "photos"
    foreign.mkdir()
    for name in ("a.jpg", "b.jpg", "c.jpg", "notes.txt"):
        (foreign / name).write_text("x")
    (foreign / ".hidden").write_text("x")
    assert main(["run", "--scene", str(tmp_path / "scene"), "--system", "system1", "--out", str(foreign)]) == 2
    assert "holds other files (a.jpg, b.jpg, c.jpg and 1 more) and no run" in capsys.readouterr().err
    assert len(list(foreign.iterdir())) == 5
    # a run folder (here one the run had begun: its plan) is a run to continue, extra files or not
    from radiant.runtime.inputs import check_run_folder

    (foreign / "plan.json").write_text("{}")
    check_run_folder(foreign)
    check_run_folder(tmp_path / "new")  # a new folder


def test_run_names_the_option_a_bad_value_came_from(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from radiant.cli import main

    for option, value, message in (("--steps-per-image", "0", "--steps-per-image must be >= 1, got 0"),
                                   ("--iters", "0", "--iters must be >= 1, got 0"),
                                   ("--seed", "-1", "--seed must be >= 0, got -1"),
                                   ("--edge-epochs", "-2", "--edge-epochs must be >= 0, got -2")):
        assert main(["run", "--scene", str(tmp_path), "--system", "system1", "--out", str(tmp_path / "r"),
                     option, value]) == 2
        assert f"radiant run: error: {message}" in capsys.readouterr().err, option
    assert main(["run", "--scene", str(tmp_path), "--system", "system1", "--out", str(tmp_path / "r"),
                 "--profile", "assumed", "--recalibrate"]) == 2
    assert "radiant run: error: --recalibrate must come with profile calibrate" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_resume_takes_the_runs_scene_and_system_from_its_plan(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import argparse

    from radiant.cli import main
    from radiant.cli.run import fill_from_run

    run = tmp_path / "run"
    run.mkdir()
    (run / "plan.json").write_text(json.dumps({"scene": "/data/survey", "system": "/systems/s.yaml"}))
    args = argparse.Namespace(scene=None, system="/other.yaml")
    fill_from_run(args, run)
    assert (args.scene, args.system) == ("/data/survey", "/other.yaml")  # what is given stays
    (run / "plan.json").write_text(json.dumps({"scene": "/data/survey"}))  # a plan of before 2026-12-25
    with pytest.raises(ValueError, match="does not record the run's system"):
        fill_from_run(argparse.Namespace(scene=None, system=None), run)
    assert main(["run", "--out", str(tmp_path / "new")]) == 2
    assert "required: --scene, --system (or --resume RUNDIR)" in capsys.readouterr().err


@pytest.mark.parametrize("profile", ["calibrate", "assumed"])
def test_a_system_too_small_for_the_scene_is_refused_before_the_calibration_and_leaves_no_folder(
        profile: str, tiny_scene: Path, tiny_system: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import radiant.runtime.calibration as calibration

    def no_calibration(*a, **k):
        raise AssertionError("calibrated")

    monkeypatch.setattr(calibration, "measure_costs", no_calibration)
    system = tmp_path / "small.yaml"
    system.write_text(tiny_system.read_text().replace("    model_bytes: [1.0e5, 1.0e4]\n",
                                                      "    model_bytes: [1.0e5, 1.0e4]\n    max_images: 1\n"))
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"small\.yaml: the system cannot hold the scene: its devices can take "
                                         r"\d+ cameras in all"):
        LocalExecutor(config(tiny_scene, system, out, profile=profile), log=lambda m: None).run()
    assert not out.exists()


def test_a_memory_cap_known_only_from_the_measured_model_size_is_checked_before_the_folder_exists(
        tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """max_gaussians becomes an image cap through the model size per image: on the profile the run
    plans with (here the system file's own, 1e5 + 1e4 k bytes: 400 Gaussians hold no image)."""
    system = tmp_path / "small.yaml"
    system.write_text(tiny_system.read_text().replace("    model_bytes: [1.0e5, 1.0e4]\n",
                                                      "    model_bytes: [1.0e5, 1.0e4]\n    max_gaussians: 400\n"))
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"small\.yaml: the system cannot hold the scene: its devices can take 0 "):
        LocalExecutor(config(tiny_scene, system, out), log=lambda m: None).run()
    assert not out.exists()
