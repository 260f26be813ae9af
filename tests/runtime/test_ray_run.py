"""The hierarchy on Ray: placement by custom resources on a multi-node cluster, the same result as
the local executor, failures survived, a role without a node refused, a stopped run resumed."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from radiant.runtime.config import Fault, RunConfig
from radiant.runtime.executor import LocalExecutor, make_executor
from radiant.runtime.messages import Message

pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class DeviceSnapshot(Message):
    """A message type with an innocent name and no declared pixels, carrying an image."""

    KIND: ClassVar[str] = "snapshot_for_test"
    device: str
    frame: np.ndarray

    def pack(self):
        return {"device": self.device}, {"frame": self.frame}

    @classmethod
    def unpack(cls, p):
        return cls(p.fields["device"], np.array(p.arrays["frame"]))

STEPS = dict(iters=30, steps_scaler=1.0, train_overrides={"densify_start": 10, "densify_every": 10,
                                                          "densify_stop": 20, "sh_increase_every": 10})


def config(scene: Path, system: Path, out: Path, **kw) -> RunConfig:
    # the system file's (assumed) profile: these tests check the runtime, tests/runtime/test_calibration.py the calibration
    base = dict(scene=scene, system=system, out=out, with_lpips=False, progress=False, num_threads=1, epochs=1,
                profile="assumed",
                checkpoint_every=10, sfm_overrides={"fallback_points": 400, "max_features": 512}, **STEPS)
    base.update(kw)
    return RunConfig(**base)  # type: ignore[arg-type]


def run(cfg: RunConfig, logs: list[str] | None = None):
    ex = make_executor(cfg, log=(logs.append if logs is not None else lambda m: None))
    try:
        res = ex.run()
    finally:
        ex.runner.shutdown()
    return ex, res


@pytest.fixture(scope="module")
def fault_free(ray_cluster, tiny_scene: Path, tiny_system: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("ray") / "run"
    return run(config(tiny_scene, tiny_system, out, executor="ray"))


def test_every_role_runs_on_the_node_offering_its_resource_and_matches_local(
        fault_free, tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    import ray

    ex, res = fault_free
    lat = json.loads((Path(ex.cfg.out) / "latency.json").read_text())
    assert lat["executor"] == "ray" and lat["privacy"]["ok"]
    offered = {n["NodeID"]: n["Resources"] for n in ray.nodes() if n["Alive"]}
    wanted = {"cloud": "radiant:cloud", **{e: f"radiant:edge:{e}" for e in lat["edges"]},
              **{d: f"radiant:device:{d}" for d in lat["devices"]}}
    assert set(lat["nodes"]) == set(wanted)
    for role, node in lat["nodes"].items():
        assert wanted[role] in offered[node], (role, node)
    for name, d in lat["devices"].items():
        assert d["node_id"] == lat["nodes"][name]
        assert d["stages"]["train"]["cpu_s"] <= d["stages"]["train"]["host_s"] * 1.0001
    # the device nodes are distinct machines in this cluster
    assert lat["nodes"]["ea-d0"] != lat["nodes"]["eb-d0"] != lat["nodes"]["cloud"]
    # the same inputs through the local executor give the same global model quality
    _, local = run(config(tiny_scene, tiny_system, tmp_path / "local", executor="local"))
    assert res["metrics"]["overall"]["psnr"] == pytest.approx(local["metrics"]["overall"]["psnr"], abs=0.1)
    assert local["latency"]["nodes"]["cloud"] == "local"


def test_a_crafted_violation_on_the_ray_path_fails_the_audit(fault_free) -> None:
    import ray

    ex, _ = fault_free
    runner = ex.runner
    assert runner.transport.audit().ok
    # a device sending pixels upward, through the same path its model takes (an object reference)
    ref = ray.put(DeviceSnapshot("ea-d0", np.full((12, 16, 3), 128, np.uint8)).encode())
    runner.send("ea-d0", "ea", ref)
    runner.flush()
    audit = runner.transport.audit()
    assert not audit.ok and "carries images" in audit.violations[-1]


def test_a_killed_device_resumes_and_a_killed_edge_fuses_again_without_retraining(
        fault_free, tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    out = tmp_path / "faulty"
    logs: list[str] = []
    cfg = config(tiny_scene, tiny_system, out, executor="ray",
                 faults=(Fault("device", "ea-d0", 15), Fault("edge", "eb", 2)))
    _, res = run(cfg, logs)
    lat = res["latency"]
    assert (out / "devices" / "ea-d0" / "fault-injected-device").exists()
    assert (out / "edges" / "eb" / "fault-injected-edge").exists()
    d = lat["devices"]["ea-d0"]
    assert d["resumed_from_step"] == 10  # the last checkpoint before step 15: at most one interval redone
    assert any("ea-d0: resumed from its checkpoint at step 10" in line for line in logs)
    attempts = {n: (out / "devices" / n / "attempts.log").read_text().splitlines() for n in lat["devices"]}
    assert len(attempts["ea-d0"]) == 2 and attempts["ea-d0"][1].startswith("train from step 10")
    assert len(attempts["ea-d1"]) == 1 and len(attempts["eb-d0"]) == 1  # the edge's crash retrained no device
    ref = fault_free[1]["metrics"]["overall"]["psnr"]
    assert res["metrics"]["overall"]["psnr"] == pytest.approx(ref, abs=0.1)
    assert lat["privacy"]["ok"]


def test_a_role_that_no_node_can_host_is_refused_before_any_training(ray_cluster, tiny_scene: Path,
                                                                     tiny_system: Path, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.runtime.ray_runner import PlacementError

    system = tmp_path / "ghost.yaml"
    system.write_text(tiny_system.read_text().replace(
        "      - {name: eb-d0, class: fast, uplink: 5.0e5}",
        "      - {name: eb-d0, class: fast, uplink: 5.0e5}\n      - {name: ghost, class: fast, uplink: 5.0e5}"))
    t0 = time.perf_counter()
    with pytest.raises(PlacementError, match=r"ghost \(radiant:device:ghost\)"):
        run(config(tiny_scene, system, tmp_path / "run", executor="ray"))
    assert time.perf_counter() - t0 < 120
    assert not (tmp_path / "run" / "devices").exists()
    # given by --address, the cluster is asked before the calibration, and the command says it in one line
    from radiant.cli import main

    rc = main(["run", "--scene", str(tiny_scene), "--system", str(system), "--out", str(tmp_path / "run2"),
               "--address", ray_cluster.address, "--profile-cache", str(tmp_path / "cache"), "--no-lpips",
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "no node of the Ray cluster offers the resource of: ghost" in err and "Traceback" not in err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run2").exists()  # no calibration, no folder
    rc = main(["run", "--scene", str(tiny_scene), "--system", str(tiny_system), "--out", str(tmp_path / "run3"),
               "--address", ray_cluster.address, "--profile", "assumed", "--threads", "4", "--no-lpips"])
    assert rc == 2 and "needs 4, its node offers 1" in capsys.readouterr().err  # (it waited forever)


def test_a_run_stopped_by_sigint_resumes_without_retraining_finished_devices(tiny_scene: Path, tiny_system: Path,
                                                                            tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = ["python", "-m", "radiant.cli", "run", "--scene", str(tiny_scene), "--system", str(tiny_system),
           "--out", str(out), "--executor", "local", "--iters", "400", "--epochs", "1", "--no-lpips", "--no-progress",
           "--threads", "1", "--checkpoint-every", "50", "--profile", "assumed"]
    cmd[:3] = [str(Path(sys.executable).parent / "radiant")]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # SIGINT at its default in the child: a suite started in the background of a shell ignores it, and
    # Python installs no KeyboardInterrupt handler for a signal ignored at start-up
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 400
    while time.time() < deadline and not list(out.glob("devices/*/result.rdnt")):
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.2)
    finished = sorted(p.parent.name for p in out.glob("devices/*/result.rdnt"))
    assert finished, "no device finished in time"
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    assert proc.returncode != 0
    assert not (out / "metrics.json").exists()
    resume = [("--resume" if a == "--out" else a) for a in cmd]  # radiant run --resume RUNDIR
    again = subprocess.run(resume, capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    for name in finished:
        assert f"device {name}: reused its finished result" in again.stderr
        assert len((out / "devices" / name / "attempts.log").read_text().splitlines()) == 1
    assert np.isfinite(json.loads((out / "metrics.json").read_text())["overall"]["psnr"])


def ray_processes() -> set[str]:
    """(pid, command line) of this machine's Ray processes: raylets, GCS servers, workers."""
    found = set()
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if proc.name.isdigit() and ("ray::" in cmdline or "/raylet" in cmdline or "gcs_server" in cmdline):
            found.add(f"{proc.name} {cmdline[:120]}")
    return found


@pytest.mark.parametrize("sig, code, how", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGINT, 130, "Ctrl-C")])
def test_a_ray_run_stopped_by_a_signal_ends_in_one_line_and_leaves_no_actor(
        sig: int, code: int, how: str, tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """Under Ray, SIGTERM met Ray's native failure-signal handler (a stack dump, no clean-up), and
    either signal left Ray's "Task RoleActor.call failed ... will be retried" line for every
    unfinished call; now each ends as the local executor does, in the command's one line."""
    out = tmp_path / "run"
    cmd = [str(Path(sys.executable).parent / "radiant"), "run", "--scene", str(tiny_scene), "--system",
           str(tiny_system), "--out", str(out), "--executor", "ray", "--iters", "3000", "--epochs", "1",
           "--no-lpips", "--no-progress", "--threads", "1", "--profile", "assumed"]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # its own local instance
    before = ray_processes()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            env={**env, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # (as above)
    assert proc.stderr is not None
    lines = []
    for line in proc.stderr:  # the devices have their tasks once their images are listed
        lines.append(line)
        if re.match(r"\[radiant\] device \S+ \(.*\): \d+ images", line):
            break
    else:
        pytest.fail("the run ended before its devices started:\n" + "".join(lines))
    time.sleep(2.0)
    proc.send_signal(sig)
    rest, = proc.communicate(timeout=120)[1:]
    err = "".join(lines) + rest
    assert proc.returncode == code, err[-3000:]
    assert f"radiant run: interrupted ({how})" in err
    for noise in ("will be retried", "SIGTERM received", "Traceback", "stack trace"):
        assert noise not in err, err[-3000:]
    assert not (out / "metrics.json").exists()
    # its Ray instance (raylet, GCS, the role actors) went with it
    deadline = time.time() + 20
    while (left := ray_processes() - before) and time.time() < deadline:
        time.sleep(0.5)
    assert not left, left


def children_of(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    out = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(proc.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


def test_ctrl_c_at_a_terminal_during_the_calibration_stops_its_workers_quietly(
        tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """Under Ray the calibration measures its counts in worker processes. Ctrl-C at a terminal
    reaches the whole process group: each worker printed a traceback (often from inside torch's
    import), and a stop of the parent alone waited for the workers to finish their counts."""
    out = tmp_path / "run"
    cmd = [str(Path(sys.executable).parent / "radiant"), "run", "--scene", str(tiny_scene), "--system",
           str(tiny_system), "--out", str(out), "--executor", "ray", "--epochs", "1", "--no-lpips",
           "--no-progress", "--steps-per-image", "3000", "--profile-cache", str(tmp_path / "profiles")]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            env={**env, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # (as above)
    assert proc.stderr is not None
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "calibrating this host" in line:
            break
    else:
        pytest.fail("the run did not calibrate:\n" + "".join(lines))
    deadline = time.time() + 60
    while len(workers := children_of(proc.pid)) < 2 and time.time() < deadline:  # the pool's two lanes
        time.sleep(0.1)
    assert len(workers) >= 2, workers
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    rest = proc.communicate(timeout=120)[1]
    err = "".join(lines) + rest
    assert proc.returncode == 130, err[-3000:]
    assert "radiant run: interrupted (Ctrl-C)" in err
    for noise in ("Traceback", "Aborted", "SIGTERM", "stack trace"):
        assert noise not in err, err[-3000:]
    deadline = time.time() + 10
    while (alive := [w for w in workers if Path(f"/proc/{w}").exists()
                     and "(Z" not in Path(f"/proc/{w}/stat").read_text()]) and time.time() < deadline:
        time.sleep(0.2)
    assert not alive, alive


def test_fault_injection_needs_the_ray_executor(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="executor ray"):
        config(tiny_scene, tiny_system, tmp_path, faults=(Fault("device", "ea-d0", 3),))
    with pytest.raises(ValueError, match="device:NAME:step=K"):
        Fault.parse("device:ea-d0:7")
    ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path, image_roots={"nobody": tmp_path}))
    with pytest.raises(ValueError, match="unknown device"):
        ex.setup()


def test_a_role_killed_by_an_injected_fault_is_said_to_be(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """The hook ends the process as a crash would, and Ray reports it as any dead worker: the run's
    error names the fault that was asked for."""
    from radiant.runtime.pipeline import Pipeline
    from radiant.runtime.runner import LocalRunner

    cfg = config(tiny_scene, tiny_system, tmp_path, executor="ray", faults=(Fault("device", "ea-d0", 3),))
    p = Pipeline(cfg, LocalRunner())
    assert p._injected("device", "ea-d0") == " (the fault injected with --inject-fault device:ea-d0:step=3)"
    assert p._injected("device", "ea-d1") == "" and p._injected("edge", "ea-d0") == ""
    assert cfg.retries_text() == "past its 2 retries"
    assert config(tiny_scene, tiny_system, tmp_path, executor="ray", retries=0).retries_text() == "(no retries)"


def test_a_fault_past_the_device_s_last_step_is_said_not_to_fire(tiny_scene: Path, tiny_system: Path,
                                                                  tmp_path: Path) -> None:
    """It was accepted in silence, and the run ended as if no fault had been asked for."""
    from radiant.runtime.pipeline import Pipeline
    from radiant.runtime.runner import LocalRunner

    logs: list[str] = []
    cfg = config(tiny_scene, tiny_system, tmp_path / "run", executor="ray",
                 faults=(Fault("device", "ea-d0", 10_000), Fault("device", "ea-d1", 1)))
    p = Pipeline(cfg, LocalRunner(), log=logs.append)
    p.setup()
    p.plan()
    steps = p.settings.train_config(len(p.tasks["ea-d0"].cameras)).schedule().total
    assert any(f"device:ea-d0:step=10000 will not fire: the device trains {steps} steps" in m for m in logs), logs
    assert not any("ea-d1:step=1 will not fire" in m for m in logs)


def test_a_role_s_error_on_the_ray_path_reaches_the_driver_as_the_local_runner_raises_it(
        ray_cluster, tiny_scene: Path, tiny_system: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Bad input found by a role (here the cloud's planner: a system too small for the scene) is the
    role's own ValueError, in one line, as on the local path; not Ray's wrapper with the remote
    traceback in its message."""
    system = tmp_path / "small.yaml"
    system.write_text(tiny_system.read_text().replace("    model_bytes: [1.0e5, 1.0e4]\n",
                                                      "    model_bytes: [1.0e5, 1.0e4]\n    max_images: 1\n"))
    # the driver refuses such a system itself before any work (test_run_inputs); here it lets it
    # through, so that the cloud's actor, in its own process, is the one to raise
    import radiant.runtime.pipeline as pipeline

    monkeypatch.setattr(pipeline, "check_system_capacity", lambda *a, **k: None)
    with pytest.raises(ValueError, match="small.yaml.*cannot hold the scene") as info:
        run(config(tiny_scene, system, tmp_path / "run", executor="ray"))
    import ray

    assert not isinstance(info.value, ray.exceptions.RayError)
    assert "\n" not in str(info.value) and "Traceback" not in str(info.value)


def test_role_failure_names_the_role_in_one_line() -> None:
    import ray

    from radiant.errors import RunFailure
    from radiant.runtime.ray_runner import role_failure

    bad_input = ValueError("scene s: image a.jpg is not readable")
    assert role_failure("device d0", ray.exceptions.RayTaskError("call", "Traceback ...", bad_input)) is bad_input
    bug = role_failure("edge e1", ray.exceptions.RayTaskError("call", "Traceback ...", KeyError("views")))
    assert isinstance(bug, RunFailure) and str(bug) == "edge e1 failed: KeyError: 'views'"
    died = role_failure("cloud", ray.exceptions.ActorDiedError())
    assert isinstance(died, RunFailure) and str(died).startswith("cloud failed: its process died (Ray's ActorDiedError")
    assert "\n" not in str(died) and "OOM killer" not in str(died)


def test_cluster_check_lists_every_role_with_its_node(ray_cluster, tiny_system: Path, tmp_path: Path) -> None:
    """`radiant cluster check` against a running cluster (its own process: it connects and disconnects)."""
    import os
    import subprocess
    import sys

    def check(system: Path, *options: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "radiant", "cluster", "check", "--system", str(system),
                               "--address", ray_cluster.address, *options], capture_output=True, text=True,
                              timeout=120, env=os.environ.copy())

    ok = check(tiny_system)
    assert ok.returncode == 0, ok.stderr
    assert "6 of 6 roles have a node" in ok.stdout  # the cloud, two edges, three devices
    assert "(1 CPU)" in ok.stdout  # the device nodes' CPUs (conftest.CLUSTER_NODES)
    # two threads a device: the test cluster's device nodes offer one CPU each (as `radiant run
    # --address --threads 2` refuses it before any work)
    short = check(tiny_system, "--threads", "2")
    assert short.returncode == 1 and "6 of 6 roles have a node" in short.stdout
    assert "radiant cluster: error: 3 devices would wait forever for the CPUs of --threads 2:" in short.stderr
    assert "ea-d0 needs 2, its node offers 1" in short.stderr
    ghost = tmp_path / "ghost.yaml"
    ghost.write_text(tiny_system.read_text().replace(
        "      - {name: eb-d0, class: fast, uplink: 5.0e5}",
        "      - {name: eb-d0, class: fast, uplink: 5.0e5}\n      - {name: ghost, class: fast, uplink: 5.0e5}"))
    missing = check(ghost)
    assert missing.returncode == 1 and "NO NODE" in missing.stdout and "missing: ghost" in missing.stdout
    assert "radiant cluster: error: no node offers the resource of 1 role;" in missing.stderr
