"""End to end on a tiny synthetic scene: plan -> devices -> edges -> cloud -> evaluate -> export."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from radiant.runtime.executor import LocalExecutor, RunConfig

FEW_STEPS = dict(iters=30, steps_scaler=1.0, train_overrides={"densify_start": 10, "densify_every": 10,
                                                              "densify_stop": 20, "sh_increase_every": 10})


def config(scene: Path, system: Path, out: Path, **kw) -> RunConfig:
    # the system file's (assumed) profile: these tests check the runtime, not the calibration, and the
    # assumed profile gives every device cameras on this tiny scene
    return RunConfig(scene=scene, system=system, out=out, with_lpips=False, progress=False, num_threads=2,
                     sfm_overrides={"fallback_points": 400, "max_features": 512},
                     **{"epochs": 1, "profile": "assumed", **FEW_STEPS, **kw})


@pytest.mark.slow
def test_local_run_writes_every_output_and_reuses_devices(tiny_scene: Path, tiny_system: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from radiant.data.images import ImageLoader
    from radiant.gaussians.ply import load_ply

    out = tmp_path / "run"
    logs: list[str] = []
    ex = LocalExecutor(config(tiny_scene, tiny_system, out), log=logs.append)
    # Privacy, enforced: while the edges and the cloud aggregate, no image may be read.
    real_fuse = ex.schedule_fusion

    def fuse_without_images(*a, **k):
        def refuse(self, name):
            raise AssertionError(f"an image ({name}) was read during aggregation")

        with monkeypatch.context() as m:
            m.setattr(ImageLoader, "load", refuse)
            m.setattr(ImageLoader, "load_uint8", refuse)
            return real_fuse(*a, **k)

    monkeypatch.setattr(ex, "schedule_fusion", fuse_without_images)
    result = ex.run()
    for name in ("plan.json", "latency.json", "metrics.json", "global.ply", "report.md", "plan.png", "latency.png"):
        assert (out / name).exists(), name
    plan = json.loads((out / "plan.json").read_text())
    assert {r["edge"] for r in plan["regions"]} == {"ea", "eb"}
    assigned = [c for r in plan["regions"] for d in r["devices"] for c in d["cameras"]]
    assert sorted(assigned) == sorted(ex.train_names)  # every training camera on exactly one device
    assert plan["scene"] == str(tiny_scene.resolve()) and plan["system"] == str(tiny_system.resolve())
    # the imbalance reported is the kept plan's (ARP keeps its best iteration, not its last)
    totals = np.array([r["predicted"]["total"] for r in plan["regions"] if r["cameras"]])
    assert plan["final_imbalance"] == pytest.approx(np.max(np.abs(totals - totals.mean())) / totals.mean())
    assert f"{plan['final_imbalance']:.3f} in the plan it kept" in (out / "report.md").read_text()
    assert {p.name for p in (out / "edge_models").iterdir()} == {"ea.ply", "eb.ply"}  # for `radiant view`
    lat = json.loads((out / "latency.json").read_text())
    assert lat["privacy"]["ok"], lat["privacy"]
    assert set(lat["devices"]) == {"ea-d0", "ea-d1", "eb-d0"}
    d = lat["devices"]["ea-d1"]  # class speed 0.5: emulated compute = 2 x CPU time per thread (<= host time)
    train = d["stages"]["train"]
    assert d["cameras"] > 0, "the plan gave the slow device no camera: the speed check below needs one"
    assert train["emulated_s"] == pytest.approx(2 * train["cpu_s"])
    assert 0 < train["cpu_s"] <= train["host_s"] * 1.0001
    assert d["node_id"] == "local" and lat["executor"] == "local"
    from radiant.runtime.progress import read_device_progress

    for name in ("ea-d0", "ea-d1", "eb-d0"):  # what the driver's progress line reads, up to the last step
        steps = lat["devices"][name]["steps"]
        assert steps > 0 and read_device_progress(out / "devices" / name) == (steps, steps)
        assert not (out / "devices" / name / "checkpoint").exists()  # finished: its result is what is kept
    up = d["stages"]["upload"]
    assert up["emulated_s"] == pytest.approx(up["bytes"] / 2.5e5)
    e2e = lat["end_to_end"]["emulated_s"]
    edges = [lat["edges"][e]["total"]["emulated_s"] for e in ("ea", "eb")]
    assert e2e == pytest.approx(max(edges) + lat["cloud"]["stages"]["aggregate"]["emulated_s"])
    m = json.loads((out / "metrics.json").read_text())
    assert m["overall"]["n_views"] == len(ex.scene.test_cameras)
    assert m["overall"]["lpips"] is None and m["overall"]["lpips_reason"]
    assert m["boundary"]["n_views"] + m["interior"]["n_views"] == m["overall"]["n_views"]
    assert all(set(v) >= {"name", "psnr", "ssim", "lpips", "region", "boundary"} for v in m["views"])
    assert np.isfinite(m["overall"]["psnr"])
    assert len(load_ply(out / "global.ply")) == m["gaussians"] == result["metrics"]["gaussians"]
    # the cloud never saw device-level assignments; models crossed tiers, images did not
    kinds = {msg["kind"] for msg in ex.transport.summary()}
    assert "device_result" in kinds and "edge_result" in kinds
    assert not any(msg["receiver_tier"] == "cloud" and msg["device_assignment"] for msg in ex.transport.summary())

    logs2: list[str] = []
    LocalExecutor(config(tiny_scene, tiny_system, out), log=logs2.append).run()
    assert sum("reused its finished result" in line for line in logs2) == 3
    assert not any("trained its devices otherwise" in line for line in logs2)
    # the same folder with other device settings: said before the kept devices train again
    logs3: list[str] = []
    ex3 = LocalExecutor(config(tiny_scene, tiny_system, out), log=logs3.append)
    ex3.setup()
    ex3.cfg = replace(ex3.cfg, steps_scaler=2.0)  # (as a command with --steps-scaler 2 would give)
    ex3.clear_results(out)
    assert any("the run kept there trained its devices otherwise (steps_scaler 1.0 -> 2.0)" in line for line in logs3)


@pytest.mark.slow
def test_a_device_with_an_empty_model_still_gives_a_global_model(tiny_scene: Path, tiny_system: Path,
                                                                tmp_path: Path) -> None:
    from radiant.sfm import initialize_points

    calls: list[int] = []

    def init_failing_first(cameras, images, **kw):
        calls.append(len(cameras))
        res = initialize_points(cameras, images, **kw)
        if len(calls) == 1:  # the first device's SfM "finds nothing"
            res.points = res.points[:0]
            res.colors = res.colors[:0]
            res.message = "test: no points"
        return res

    out = tmp_path / "run"
    logs: list[str] = []
    ex = LocalExecutor(config(tiny_scene, tiny_system, out, epochs=0), log=logs.append,
                       initializer=init_failing_first)
    ex.run()
    first = next(iter(ex.tasks))
    assert len(ex.outcome.device_results[first].model) == 0
    assert any("empty model" in line and first in line for line in logs)
    assert "empty model" in (out / "report.md").read_text()
    m = json.loads((out / "metrics.json").read_text())
    assert m["gaussians"] > 0 and any(first in n for n in m["notes"])


@pytest.mark.slow
def test_a_device_that_keeps_failing_stops_the_run_or_is_skipped(tiny_scene: Path, tiny_system: Path,
                                                                 tmp_path: Path) -> None:
    empty = tmp_path / "no-images"
    empty.mkdir()
    with pytest.raises(RuntimeError, match=r"device eb-d0 failed.*missing under"):
        LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "fail", epochs=0,
                             image_roots={"eb-d0": empty}), log=lambda m: None).run()
    assert not (tmp_path / "fail" / "metrics.json").exists()
    logs: list[str] = []
    ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "skip", epochs=0, image_roots={"eb-d0": empty},
                              on_device_failure="skip"), log=logs.append)
    res = ex.run()
    assert set(res["latency"]["failed"]) == {"eb-d0", "eb"}  # eb had no other device to fuse
    assert set(res["latency"]["devices"]) == {"ea-d0", "ea-d1"}
    assert any("eb-d0 failed and is missing from the global model" in n for n in res["metrics"]["notes"])
    report = (tmp_path / "skip" / "report.md").read_text()
    assert "missing from the global model" in report
    # named in the plan's table and the latency table too, not only in the notes
    assert "eb-d0 (" in report and "; **failed**, missing)" in report
    assert "| eb-d0 (**failed**: missing from the global model) |" in report
    assert res["metrics"]["gaussians"] > 0


def test_failed_edges_are_named_when_the_cloud_has_nothing_to_fuse(tiny_scene: Path, tiny_system: Path,
                                                                   tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from radiant.runtime.roles import Edge

    def broken(self: Edge) -> None:
        raise ValueError(f"edge {self.name} cannot fuse today")

    monkeypatch.setattr(Edge, "fuse", broken)
    with pytest.raises(RuntimeError, match=r"no edge models.*failed edges: e[ab]: .*cannot fuse today"):
        LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", epochs=0), log=lambda m: None).run()
    assert not (tmp_path / "run" / "metrics.json").exists()
