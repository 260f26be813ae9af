"""Calibrated planning (issue 12): the step rule, profiles measured for the run's own configuration,
their cache, and prediction beside outcome in latency.json."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from radiant.runtime import calibration, cost_measurement, fusion_timing, profile_document, profile_pricing
from radiant.runtime import calibration_job as run_calibration_module
from radiant.runtime.calibration_job import calibration_lanes, sfm_view
from radiant.runtime.config import RunConfig, StepRule
from radiant.runtime.executor import LocalExecutor

SFM = {"fallback_points": 400, "max_features": 512}


def config(scene: Path, system: Path, out: Path, cache: Path, **kw) -> RunConfig:
    base = dict(scene=scene, system=system, out=out, with_lpips=False, progress=False, num_threads=2, epochs=1,
                schedule="short", step_rule="per_image", steps_per_image=8, sfm_overrides=SFM, profile_cache=cache)
    return RunConfig(**{**base, **kw})  # type: ignore[arg-type]


def test_step_rule_gives_more_steps_to_more_images() -> None:
    from radiant.runtime.roles import DeviceConfig
    from radiant.train import TrainConfig

    rule = StepRule("per_image", steps_per_image=40, schedule="short")
    dc = DeviceConfig("d", "e", Path("."), TrainConfig(steps_scaler=0.5), step_rule=rule)
    totals = [dc.train_for(k).schedule().total for k in (1, 5, 10, 20)]
    assert totals == [20, 100, 200, 400]  # 40 steps per image x steps_scaler 0.5
    short = dc.train_for(20)
    assert short.densify_start == 80 and short.densify_stop == 560  # the short schedule follows the device's steps
    fixed = DeviceConfig("d", "e", Path("."), TrainConfig(iters=300), step_rule=StepRule("fixed", iters=300))
    assert {fixed.train_for(k).schedule().total for k in (1, 50)} == {300}
    with pytest.raises(ValueError, match="step rule"):
        StepRule("per_epoch")  # type: ignore[arg-type]


def test_default_counts_stay_small_and_increasing() -> None:
    assert cost_measurement.default_counts(175, 7) == (3, 6, 12, 19)  # 1/8, 1/4, 1/2, 3/4 of a 25-image share
    assert cost_measurement.default_counts(175, 9) == (2, 5, 10, 15)
    assert cost_measurement.default_counts(16, 7) == (1, 2, 3)  # a 2-image share: no further than three
    assert cost_measurement.default_counts(2, 9) == (1, 2)
    for n, d in ((200, 3), (40, 9), (1000, 64)):
        for fixed in (False, True):
            c = cost_measurement.default_counts(n, d, fixed)
            assert list(c) == sorted(set(c)) and c[-1] <= n
    # under a fixed step count: two counts (1/2 and 1 share), none that SfM cannot triangulate
    assert cost_measurement.default_counts(105, 9, fixed_steps=True) == (6, 12)  # a 12-image share
    assert cost_measurement.default_counts(16, 7, fixed_steps=True) == (2, 3)
    assert cost_measurement.default_counts(1, 9, fixed_steps=True) == (1,)  # a one-image scene: all it has


def test_a_calibration_times_the_steps_after_the_model_stops_changing() -> None:
    """The truncated calibration run trains until densification has stopped and the SH degree is
    full, plus a window of 5 % of the run; too short a tail is trained whole."""
    from radiant.runtime.config import short_schedule
    from radiant.train import TrainConfig

    demo = TrainConfig(iters=20_000, steps_scaler=0.1, **short_schedule(20_000, 0.1))  # 2,000 steps
    assert cost_measurement.timed_steps(demo) == (1400, 1500)  # densification stops at 70 %
    paper = TrainConfig(iters=20_000, steps_scaler=0.1)  # 2,000 steps, densify until 1,500, SH full at 300
    assert cost_measurement.timed_steps(paper) == (1500, 1600)
    plain = TrainConfig(iters=1000, densify=False, sh_increase_every=0)
    assert cost_measurement.timed_steps(plain) == (50, 100)  # past the first window's one-time costs
    late = TrainConfig(iters=1000, densify_stop=930)
    assert cost_measurement.timed_steps(late) is None  # 70 steps left: less than two windows
    assert cost_measurement.timed_steps(TrainConfig(iters=30)) is None


def test_a_truncated_calibration_measures_the_final_model(tiny_scene: Path, tiny_system: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Trained to its timed window, a count has the Gaussians (and bytes) of the whole run, since
    nothing is added or pruned after densification; its time covers the untrained steps too."""
    ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", tmp_path / "cache", profile="assumed",
                              num_threads=1, step_rule="fixed", iters=240))
    ex.prepare()
    job = cost_measurement.CalibrationJob(
        [ex.loader.camera(n) for n in ex.train_names], ex.loader.load, ex.train_xy, ex.settings.train_config,
        ex.settings.sfm_options(), ex.settings.aggregation(1), "aggregate", "aggregate", 1, {})
    cut = cost_measurement.timed_steps(job.train_for(6))
    assert cut == (168, 188)  # densified until 70 % of 240 steps, then a 20-step window
    logged: list[str] = []
    truncated = cost_measurement.measure_costs(job, [6], log=logged.append)
    monkeypatch.setattr(cost_measurement, "timed_steps", lambda train: None)
    whole = cost_measurement.measure_costs(job, [6])
    assert truncated["gaussians"] == whole["gaussians"] and truncated["model_bytes"] == whole["model_bytes"]
    assert truncated["train_s"][0] > 0 and "188 trained and the rest continued" in logged[0]


def calibration_job(tiny_scene: Path, tiny_system: Path, tmp_path: Path, *, epochs: int = 1,
                    **overrides: Any) -> cost_measurement.CalibrationJob:
    """The calibration job of a run of the tiny scene (its edges and cloud aggregating ``epochs``)."""
    ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", tmp_path / "cache", profile="assumed",
                              **overrides))
    ex.prepare()
    return cost_measurement.CalibrationJob(
        [ex.loader.camera(n) for n in ex.train_names], ex.loader.load, ex.train_xy, ex.settings.train_config,
        ex.settings.sfm_options(), ex.settings.aggregation(epochs), "aggregate", "aggregate", epochs, {})


@pytest.mark.slow
def test_profile_predicts_a_held_out_count(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """Fitted on 2, 4 and 8 images, the costs are monotone and the profile predicts 6 images' model
    size within 40 %."""
    from radiant.plan import fit_profile
    from radiant.plan.costs import Polynomial

    job = calibration_job(tiny_scene, tiny_system, tmp_path, steps_per_image=25)
    pts = cost_measurement.measure_costs(job, [2, 4, 8])
    entry = fit_profile({k: v for k, v in pts.items() if k not in ("gaussians", "aggregate_epochs")},
                        degrees=profile_document.CALIBRATION_DEGREES)
    k = np.linspace(0, 50, 101)
    for key in ("train_s", "init_s", "model_bytes", "aggregate_s"):
        assert np.all(np.diff(Polynomial.of(entry[key])(k)) >= 0), key  # monotone in k
    held = cost_measurement.measure_costs(job, [6])
    # The held-out check uses the model size: deterministic on one thread, so the test cannot fail
    # because the machine is busy. How well the fitted *times* predict a run is measured by the runs
    # themselves (latency.json's predicted/emulated ratios; docs/plan.md), never by a timed test.
    predicted = Polynomial.of(entry["model_bytes"]).at(6)
    measured = held["model_bytes"][0]
    assert predicted == pytest.approx(measured, rel=0.4), (pts, held)
    assert all(t > 0 for t in [*pts["train_s"], *held["train_s"]])
    assert pts["train_s"][2] > pts["train_s"][0]  # 8 images train 4x the steps of 2


def test_the_aggregation_is_timed_on_enough_epochs_and_continued() -> None:
    """A count's aggregation retrains at least AGGREGATION_MIN_STEPS steps (or every epoch) and
    continues the rest at an epoch's time."""
    m = fusion_timing.AGGREGATION_MIN_STEPS
    assert fusion_timing.aggregation_epochs(10, 19) == 3  # 57 steps of 190
    assert fusion_timing.aggregation_epochs(10, 3) == 10  # 30 steps: all of them
    assert fusion_timing.aggregation_epochs(0, 5) == 0
    for epochs in (1, 3, 10, 25):
        for views in (1, 2, 7, 40, 200):
            timed = fusion_timing.aggregation_epochs(epochs, views)
            assert 1 <= timed <= epochs and timed * views >= min(m, epochs * views)
            assert timed == epochs or (timed - 1) * views < m  # no more than needed


def test_a_count_times_part_of_the_aggregation_and_reports_it(tiny_scene: Path, tiny_system: Path,
                                                              tmp_path: Path) -> None:
    job = calibration_job(tiny_scene, tiny_system, tmp_path, epochs=40, num_threads=1, steps_per_image=10)
    logged: list[str] = []
    pts = cost_measurement.measure_costs(job, [4], log=logged.append)
    assert pts["aggregate_epochs"] == [40.0] and pts["aggregate_s"][0] > 0
    assert "aggregate" in logged[0] and "(40 epochs, 10 timed and the rest continued)" in logged[0], logged


def test_the_largest_count_times_the_cloud_on_its_threads(tiny_scene: Path, tiny_system: Path,
                                                          tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the cloud fuses on more threads than an edge (a local Ray instance), the largest count's
    aggregation is timed on the cloud's threads too, and the cloud is priced by the ratio."""
    from dataclasses import replace

    job = replace(calibration_job(tiny_scene, tiny_system, tmp_path, epochs=2, num_threads=1, steps_per_image=10),
                  cloud_threads=2)
    logged: list[str] = []
    timed_unseen: list[int] = []  # the real timing, recorded (lanes=1: the counts run in this process)
    real = cost_measurement.step_per_unseen_gaussian

    def spy(model, *a, **k):  # type: ignore[no-untyped-def]
        timed_unseen.append(len(model))
        return real(model, *a, **k)

    monkeypatch.setattr(cost_measurement, "step_per_unseen_gaussian", spy)
    pts = cost_measurement.measure_costs(job, [2, 4], log=logged.append)
    assert pts["aggregate_cloud_s"][0] == 0.0 and pts["aggregate_cloud_s"][1] > 0  # the largest count only
    assert "on the cloud's 2 threads" in logged[1] and "cloud's" not in logged[0]
    factor = profile_document.cloud_aggregate_factor(pts)
    assert factor == pytest.approx(pts["aggregate_cloud_s"][1] / pts["aggregate_s"][1])
    assert profile_document.cloud_aggregate_factor({**pts, "aggregate_cloud_s": [0.0, 0.0]}) == 1.0
    assert profile_document.cloud_aggregate_factor({k: v for k, v in pts.items() if k != "aggregate_cloud_s"}) == 1.0
    # CPU per thread on two threads is no less than half of one thread's: a timing below is noise
    fast = {**pts, "aggregate_cloud_s": [0.0, 0.1 * pts["aggregate_s"][1]]}
    assert profile_document.cloud_aggregate_factor(fast, 2) == 0.5
    assert profile_document.cloud_aggregate_factor(fast) == pytest.approx(0.1)  # (threads unknown: as measured)
    # how the fusion grows with its model: the largest count's owned Gaussians (ownership against the
    # scene's other cameras keeps at most all of them), the second largest times an unseen Gaussian
    assert pts["owned_per_view"][0] == 0.0 and 0 < pts["owned_per_view"][1] <= pts["gaussians"][1] / 4
    assert pts["aggregate_step_per_gaussian_s"][1] == 0.0 and pts["aggregate_step_per_gaussian_s"][0] >= 0.0
    assert timed_unseen == [int(pts["gaussians"][0])]  # once, on the second largest (2-image) count's model
    growth = profile_document.aggregate_growth(pts)
    assert growth is not None and growth["gaussians"] == pts["gaussians"][1]


def test_the_cloud_is_priced_on_its_own_threads(tiny_system: Path, tmp_path: Path) -> None:

    from radiant.plan import load_system

    ks = [5.0, 10.0]
    points = {"k": ks, "train_s": [0.05 * k * k for k in ks], "init_s": [0.1 * k for k in ks],
              "model_bytes": [1e4 * k for k in ks], "gaussians": [40.0 * k for k in ks],
              "aggregate_s": [0.01 * k for k in ks], "aggregate_cloud_s": [0.0, 0.06],
              "aggregate_epochs": [1.0] * 2}
    path, job = _profile_file(tmp_path, points), _profile_job()
    system, _host, doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    assert doc["cloud_aggregate_factor"] == pytest.approx(0.6)
    assert system.cloud.aggregate_s.at(20) == pytest.approx(0.6 * system.edges[0].aggregate_s.at(20))


def test_a_fusion_past_the_count_s_model_size_pays_per_gaussian(tiny_system: Path, tmp_path: Path) -> None:
    """Past the views whose owned Gaussians outnumber the largest count's model, every step also pays
    for each further Gaussian: epochs * V * c * (rho V - G)."""
    from types import SimpleNamespace

    from radiant.plan import load_system

    ks = [5.0, 10.0]
    points = {"k": ks, "train_s": [0.05 * k * k for k in ks], "init_s": [0.1 * k for k in ks],
              "model_bytes": [1e4 * k for k in ks], "gaussians": [400.0, 1000.0],
              "aggregate_s": [0.01 * k for k in ks], "owned_per_view": [0.0, 20.0],
              "aggregate_step_per_gaussian_s": [0.0, 1e-6], "aggregate_epochs": [1.0] * 2}
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(profile_document.profile_document(points, "key", {}, {}, 1.0)))
    job = SimpleNamespace(aggregation=SimpleNamespace(epochs=2), edge_mode="aggregate", cloud_mode="aggregate",
                          cloud_epochs=3, configuration={"step_rule": {"kind": "per_image"}})
    system, host, _doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    per_view = 0.01  # the largest count's cost per view, one epoch
    assert system.edges[0].aggregate_s.at(40) == pytest.approx(2 * per_view * 40)  # 20 * 40 < 1000: no growth
    assert system.cloud.aggregate_s.at(200) == pytest.approx(3 * per_view * 200 + 3 * 200 * 1e-6 * (20 * 200 - 1000))
    points.pop("owned_per_view")
    path.write_text(json.dumps(profile_document.profile_document(points, "key", {}, {}, 1.0)))
    system, _host, _doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    assert system.cloud.aggregate_s.at(200) == pytest.approx(3 * per_view * 200)  # not measured: per view only


@pytest.mark.slow
def test_parallel_lanes_measure_the_same_work(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """Two counts measured at once in two worker processes train exactly the models they train one
    after another here (one thread each: deterministic), and each is timed."""
    job = calibration_job(tiny_scene, tiny_system, tmp_path, num_threads=1, steps_per_image=10)
    logged: list[str] = []
    serial = cost_measurement.measure_costs(job, [2, 5], lanes=1)
    parallel = cost_measurement.measure_costs(job, [2, 5], log=logged.append, lanes=2)
    for key in ("k", "model_bytes", "gaussians", "sfm"):
        assert parallel[key] == serial[key], key
    assert all(t > 0 for t in parallel["train_s"]) and all(t > 0 for t in parallel["aggregate_s"])
    assert len(logged) == 2 and all("2 at once" in m for m in logged)


def test_calibration_lanes_follow_how_the_run_shares_the_cores(tiny_scene: Path, tiny_system: Path,
                                                               tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    monkeypatch.setattr(os, "cpu_count", lambda: 4)

    def lanes(**kw) -> int:
        return calibration_lanes(config(tiny_scene, tiny_system, tmp_path / "run", tmp_path / "cache", **kw))

    assert lanes(num_threads=None) == 1  # the local executor: one device after another
    assert lanes(executor="ray", num_threads=None) == 4  # a local Ray instance: one device per core
    assert lanes(executor="ray", num_threads=2) == 2
    assert lanes(executor="ray", num_threads=1, address="10.0.0.1:6379") == 1  # devices on other nodes


def _fake_points(calls: list[tuple[int, ...]]):
    def measure(job, counts, log=None, lanes=1):
        calls.append(tuple(counts))
        ks = [float(k) for k in counts]
        return {"k": ks, "train_s": [2.0 * k for k in ks], "init_s": [0.1 * k for k in ks],
                "model_bytes": [1e4 * k for k in ks], "gaussians": [40.0 * k for k in ks],
                "aggregate_s": [0.5 * k for k in ks], "aggregate_epochs": [1.0] * len(ks)}
    return measure


def test_profile_cache_is_reused_and_invalidated(tiny_scene: Path, tiny_system: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, ...]] = []
    monkeypatch.setattr(calibration, "measure_costs", _fake_points(calls))
    cache = tmp_path / "cache"

    def prepare(**kw) -> LocalExecutor:
        ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", cache, **kw), log=lambda _m: None)
        ex.prepare()
        return ex

    first = prepare()
    assert first.profile_choice.source == "calibrated" and len(calls) == 1
    files = list(cache.glob("*.json"))
    assert len(files) == 1 and first.profile_choice.path == str(files[0])
    doc = json.loads(files[0].read_text())
    assert doc["configuration"]["step_rule"]["steps_per_image"] == 8 and doc["host_identity"]["cpus"]
    # every class is the host profile over its speed; caps kept; edges and cloud on the measured aggregation
    fast = first.system.classes["fast"]
    slow = first.system.classes["slow"]
    assert fast.train_s.at(10) == pytest.approx(20.0) and slow.train_s.at(10) == pytest.approx(40.0)
    assert slow.model_bytes.at(10) == pytest.approx(1e5) and slow.speed == 0.5
    assert first.system.edges[0].aggregate_s.at(10) == pytest.approx(5.0)  # 1 epoch measured, 1 epoch run
    assert first.system.cloud.aggregate_s.at(10) == pytest.approx(5.0)

    again = prepare(seed=3)  # the seed does not change what the work costs: the cache is reused
    assert again.profile_choice.source == "cached" and len(calls) == 1
    assert again.profile_choice.host_s == 0.0

    # the default counts follow the system's mean share and are part of the key: a system whose share
    # gives other counts does not reuse a profile fitted below its devices' sizes
    with monkeypatch.context() as m:
        m.setattr(run_calibration_module, "default_counts", lambda n, d, fixed=False: (1, 2, 5))
        other = prepare()
    assert other.profile_choice.source == "calibrated" and calls[-1] == (1, 2, 5) and len(calls) == 2
    calls.pop()
    (cache / Path(other.profile_choice.path).name).unlink()

    changed = prepare(steps_per_image=16)  # another configuration: measured again, under another key
    assert changed.profile_choice.source == "calibrated" and len(calls) == 2
    assert len(list(cache.glob("*.json"))) == 2
    prepare(downscale=2.0)
    assert len(calls) == 3
    prepare(fusion_adam="visible")  # the fusions' optimiser changes what a fusion costs
    prepare(aggregation="paper")  # and so does the paper's aggregation, timed on its own loop
    assert len(calls) == 5

    files[0].write_text("{not json")  # a damaged cache entry is measured again, not trusted
    assert prepare().profile_choice.source == "calibrated" and len(calls) == 6
    good = json.loads(files[0].read_text())
    files[0].write_text(json.dumps({**good, "aggregate_growth": "fast"}))  # valid JSON, a wrong shape
    assert prepare().profile_choice.source == "calibrated" and len(calls) == 7

    assumed = prepare(profile="assumed")
    assert assumed.profile_choice.source == "assumed" and len(calls) == 7
    assert assumed.system.classes["fast"].train_s.as_list() == [5.0, 1.0]
    given = prepare(profile=str(files[0]))
    assert given.profile_choice.source == "file" and given.system.classes["fast"].train_s.at(10) == pytest.approx(20.0)
    with pytest.raises(FileNotFoundError, match="nope.json"):
        prepare(profile=str(tmp_path / "nope.json"))


def test_a_reused_profile_says_its_age_and_recalibrate_measures_it_again(
        tiny_scene: Path, tiny_system: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A cache entry is keyed by configuration and host, not by the host's speed that day (a shared VM
    trained the same job 1.4-1.5x slower a day after calibrating it): a reuse says how old the profile
    is, and ``recalibrate`` measures it again and replaces the entry."""
    import os
    from datetime import UTC, datetime

    calls: list[tuple[int, ...]] = []
    monkeypatch.setattr(calibration, "measure_costs", _fake_points(calls))
    cache = tmp_path / "cache"
    logs: list[str] = []

    def prepare(**kw) -> LocalExecutor:
        ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", cache, **kw), log=logs.append)
        ex.prepare()
        return ex

    first = prepare()
    doc_path = Path(first.profile_choice.path or "")
    doc = json.loads(doc_path.read_text())
    measured = datetime.fromisoformat(doc["measured_at"])
    assert abs((datetime.now(UTC) - measured).total_seconds()) < 60
    assert first.profile_choice.measured_at == doc["measured_at"] and first.profile_choice.age_h is None

    doc["measured_at"] = "2026-01-01T00:00:00+00:00"  # an old entry
    doc_path.write_text(json.dumps(doc))
    again = prepare()
    assert again.profile_choice.source == "cached" and len(calls) == 1
    age = (datetime.now(UTC) - datetime(2026, 1, 1, tzinfo=UTC)).total_seconds() / 3600
    assert again.profile_choice.age_h == pytest.approx(age, abs=0.1)
    assert again.profile_choice.as_dict()["measured_at"] == "2026-01-01T00:00:00+00:00"
    assert any("reusing the calibrated profile" in m and "days ago" in m and "--recalibrate" in m for m in logs)

    del doc["measured_at"]  # written before the field existed: the file's time
    doc_path.write_text(json.dumps(doc))
    os.utime(doc_path, (1.7e9, 1.7e9))
    old = prepare()
    assert old.profile_choice.measured_at == datetime.fromtimestamp(1.7e9, UTC).isoformat(timespec="seconds")

    fresh = prepare(recalibrate=True)
    assert fresh.profile_choice.source == "calibrated" and len(calls) == 2
    assert any("measuring again as asked (--recalibrate)" in m for m in logs)
    redone = json.loads(doc_path.read_text())  # the entry replaced, under the same key
    assert redone["key"] == doc["key"] and "measured_at" in redone and list(cache.glob("*.json")) == [doc_path]
    assert prepare().profile_choice.source == "cached" and len(calls) == 2

    with pytest.raises(ValueError, match="recalibrate must come with profile calibrate"):
        config(tiny_scene, tiny_system, tmp_path / "run", cache, profile="assumed", recalibrate=True)


@pytest.mark.slow
def test_run_reports_prediction_beside_outcome(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = config(tiny_scene, tiny_system, out, tmp_path / "cache", profile_counts=(2, 4))
    result = LocalExecutor(cfg, log=lambda _m: None).run()
    lat = json.loads((out / "latency.json").read_text())
    assert lat["profile"]["source"] == "calibrated" and lat["profile"]["counts"] == [2, 4]
    assert 0 < lat["profile"]["share_of_run"] < 1
    plan = json.loads((out / "plan.json").read_text())
    working = [d for d in lat["devices"].values() if d["cameras"] > 0]
    assert working
    for d in lat["devices"].values():
        if d["cameras"] == 0:  # a device the plan gave no camera has nothing predicted to compare with
            continue
        for st in ("init", "train", "upload"):
            s = d["stages"][st]
            assert s["predicted_s"] > 0, (st, d)
            assert s["ratio"] == pytest.approx(s["emulated_s"] / s["predicted_s"])
        assert d["total"]["predicted_s"] > 0
        assert d["total"]["ratio"] == pytest.approx(d["total"]["emulated_s"] / d["total"]["predicted_s"])
    for e in lat["edges"].values():
        assert e["total"]["ratio"] == pytest.approx(e["total"]["emulated_s"] / e["total"]["predicted_s"])
    e2e = lat["end_to_end"]
    assert e2e["predicted_s"] == pytest.approx(plan["predicted_latency"])
    assert e2e["ratio"] == pytest.approx(e2e["emulated_s"] / e2e["predicted_s"])
    reg = lat["regions"]
    assert set(reg["emulated_s"]) == {"ea", "eb"} and reg["imbalance_emulated"] is not None
    # devices train 8 steps per image they were given
    cameras = {d["device"]: len(d["cameras"]) for r in plan["regions"] for d in r["devices"]}
    for name, res in result["latency"]["devices"].items():
        assert res["cameras"] == cameras[name] and res["steps"] == 8 * cameras[name]
    report = (out / "report.md").read_text()
    assert "Prediction against outcome" in report and "calibrated on this host" in report
    # the second run with the same configuration reuses the profile
    lat2 = LocalExecutor(cfg, log=lambda _m: None).run()["latency"]
    assert lat2["profile"]["source"] == "cached" and lat2["profile"]["host_s"] == 0.0
    assert lat2["profile"]["age_h"] < 1.0 and lat2["profile"]["measured_at"] == lat["profile"]["measured_at"]
    # in the words of the log's line ("measured 2 min ago"), not "0.0 h"
    assert re.search(r"cache reused\)[^\n]*, measured \d+ min before this run \(.*`--recalibrate`",
                     (out / "report.md").read_text())


def test_plan_calibrate_plans_on_the_run_profile(tiny_scene: Path, tiny_system: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    calls: list[tuple[int, ...]] = []
    monkeypatch.setattr(calibration, "measure_costs", _fake_points(calls))
    plan_only = ["plan", "--scene", str(tiny_scene), "--system", str(tiny_system), "--no-figures"]
    common = [*plan_only, "--profile-cache", str(tmp_path / "cache"), "--schedule", "short", "--steps-per-image", "8"]
    assert main([*plan_only, "--out", str(tmp_path / "assumed.json")]) == 0
    assert main([*common, "--out", str(tmp_path / "cal.json"), "--calibrate"]) == 0
    assert len(calls) == 1 and "cost profile: calibrated" in capsys.readouterr().out
    assumed = json.loads((tmp_path / "assumed.json").read_text())
    cal = json.loads((tmp_path / "cal.json").read_text())
    # the fake host: train 2 s per image at speed 1, 4 s on the slow class; the assumed file: 5 + k s
    dev = {d["device"]: d for r in cal["regions"] for d in r["devices"]}
    k = len(dev["ea-d1"]["cameras"])
    assert dev["ea-d1"]["predicted"]["train"] == pytest.approx(4.0 * k)
    assert cal["predicted_latency"] != pytest.approx(assumed["predicted_latency"])
    assert main([*common, "--out", str(tmp_path / "again.json"), "--calibrate"]) == 0
    assert len(calls) == 1 and "cost profile: cached" in capsys.readouterr().out
    assert main([*common, "--out", str(tmp_path / "x.json"), "--calibrate", "--profile", "p.json"]) == 2


def test_plan_calibrate_measures_the_profile_radiant_run_then_reuses(tiny_scene: Path, tiny_system: Path,
                                                                      tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """``radiant plan --calibrate`` with a run's options writes the cache entry ``radiant run`` with
    the same options reads: the same executor (Ray's one thread per device and a count per core, by
    default), epochs, fusion and training options, so the run that follows does not calibrate again."""
    from radiant.cli import build_parser, main
    from radiant.cli.run import run_config_from_args

    calls: list[tuple[int, ...]] = []
    monkeypatch.setattr(calibration, "measure_costs", _fake_points(calls))
    cache = tmp_path / "cache"
    options = ["--scene", str(tiny_scene), "--system", str(tiny_system), "--profile-cache", str(cache),
               "--schedule", "short", "--steps-per-image", "8", "--cloud-epochs", "3", "--downscale", "2"]

    def run_profile(*extra: str) -> str:
        args = build_parser().parse_args(["run", *options, "--out", str(tmp_path / "run"), *extra])
        ex = LocalExecutor(run_config_from_args(args), log=lambda _m: None)
        ex.prepare()
        return ex.profile_choice.source

    assert main(["plan", *options, "--out", str(tmp_path / "plan.json"), "--calibrate", "--no-figures"]) == 0
    assert len(calls) == 1
    assert run_profile() == "cached" and len(calls) == 1
    # another configuration is another entry: the local executor's threads, other epochs
    assert run_profile("--executor", "local") == "calibrated" and len(calls) == 2
    assert run_profile("--cloud-epochs", "5") == "calibrated" and len(calls) == 3


def test_calibration_runs_sfm_at_the_devices_sfm_size(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """A run trained at 1/2 size: its devices run SfM on the full-size images (issue 15), so the
    calibration's measured jobs must too (it fitted 2.5-3.2x too few Gaussians when it did not)."""
    from radiant.sfm.result import InitResult

    seen: list[tuple[int, int]] = []

    def initializer(cameras, images, **kw):  # type: ignore[no-untyped-def]
        seen.extend((int(im.shape[1]), int(im.shape[0])) for im in images)
        assert all((c.width, c.height) == (im.shape[1], im.shape[0]) for c, im in zip(cameras, images, strict=True))
        pts = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
        return InitResult(points=pts, colors=np.full((50, 3), 128, np.uint8), seconds=0.0, method="sfm", message="")

    ex = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run", tmp_path / "cache", profile="assumed",
                              downscale=2.0, steps_per_image=2))
    ex.prepare()
    full = ex.scene.camera(ex.train_names[0])
    job = cost_measurement.CalibrationJob(
        [ex.loader.camera(n) for n in ex.train_names], ex.loader.load, ex.train_xy, ex.settings.train_config, ex.settings.sfm_options(),
        ex.settings.aggregation(0), "aggregate", "aggregate", 0, {}, initializer=initializer, sfm_view=sfm_view(ex.cfg, ex.scene, ex.train_names))
    cost_measurement.measure_costs(job, [2, 3])
    assert seen and set(seen) == {(full.width, full.height)}  # warm-up and both counts, at full size
    ex1 = LocalExecutor(config(tiny_scene, tiny_system, tmp_path / "run1", tmp_path / "cache", profile="assumed"))
    ex1.prepare()
    assert sfm_view(ex1.cfg, ex1.scene, ex1.train_names) is None  # trained at full size: SfM's images are the training images


def _profile_file(tmp_path: Path, points: dict) -> Path:
    """A profiles.json of the calibration points ``points``, as a run's calibration writes it."""
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(profile_document.profile_document(points, "key", {}, {}, 1.0)))
    return path


def _profile_job() -> Any:
    """What :func:`profile_pricing.apply_profile` reads of a calibration job: one epoch, the per-image rule."""
    from types import SimpleNamespace

    return SimpleNamespace(aggregation=SimpleNamespace(epochs=1), edge_mode="aggregate", cloud_mode="aggregate",
                           cloud_epochs=1, configuration={"step_rule": {"kind": "per_image"}})


@pytest.mark.parametrize(("fallback_k", "floored"), [(1.0, True), (4.0, False)])
def test_a_count_too_small_to_triangulate_sets_the_least_training_time(tiny_system: Path, tmp_path: Path,
                                                                       fallback_k: float, floored: bool) -> None:
    """A count below the fitted ones whose SfM fell back (one image) trained random points at more
    than the fit says: every job costs at least that. A fallback inside the fitted counts is that
    patch's failure and sets no floor of its own; where no one-image count was measured, one image
    is priced as two (random points are no cheaper than SfM's)."""

    from radiant.plan import load_system

    ks = [fallback_k, 2.0, 3.0, 6.0] if fallback_k < 2 else [2.0, 3.0, fallback_k, 6.0]
    sfm = [k != fallback_k for k in ks]
    points = {"k": ks, "train_s": [16.0 if k == fallback_k else 5.0 * k for k in ks],
              "init_s": [0.1 * k for k in ks], "model_bytes": [1e4 * k for k in ks], "gaussians": [40.0 * k for k in ks],
              "aggregate_s": [0.1 * k for k in ks], "aggregate_epochs": [1.0] * 4, "sfm": sfm}
    path, job = _profile_file(tmp_path, points), _profile_job()
    system, host, _doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    assert host.train_s.at(6) == pytest.approx(30.0, rel=1e-6)  # the fit, unchanged where it is larger
    if floored:
        assert host.train_s.at(1) == pytest.approx(16.0) and host.train_s.at(2) == pytest.approx(16.0)
        device = system.edges[0].devices[0]
        assert device.cls.train_s.at(1) == pytest.approx(16.0 / device.cls.speed)
    else:
        assert host.train_s.at(1) == pytest.approx(host.train_s.at(2)) == pytest.approx(10.0, rel=1e-6)
        assert host.train_s.at(3) == pytest.approx(15.0, rel=1e-6)
    # the report names every count measured, those fallen back apart
    from radiant.runtime.report import profile_line

    _system, choice = calibration.resolve_profile(str(path), load_system(tiny_system), job, counts=())  # type: ignore[arg-type]
    assert sorted(choice.counts + choice.fallback_counts) == [int(k) for k in sorted(ks)]
    assert choice.fallback_counts == (int(fallback_k),)
    line = profile_line({**choice.as_dict(), "source": "calibrated", "share_of_run": 0.1})
    assert f"measuring {sorted(int(k) for k in ks)} images ({int(fallback_k)} with SfM fallen back" in line


@pytest.mark.parametrize(("rule", "density"), [("per_image", "growing"), ("per_image", "level"),
                                             ("per_image", "between"), ("fixed", "growing")])
def test_calibrated_costs_grow_linearly_past_the_measured_counts(tiny_system: Path, tmp_path: Path, rule: str,
                                                                  density: str) -> None:
    """Edges and the cloud aggregate far more views than a calibration count, and devices train on
    more images than the largest count: past it the fitted aggregation grows in proportion to the
    views at the largest count's cost per view (a view costs about the same once a part is larger
    than a view's footprint). Per-image training continues along the fit's tangent where the two
    largest counts' Gaussians per image still grew in proportion to the images, at the largest
    count's cost per image where they had levelled off, and in between by how much they grew. Under
    a fixed step count the training time stays where the largest count left it (the steps do not
    grow with the images)."""
    from types import SimpleNamespace

    from radiant.plan import load_system

    ks = [5.0, 10.0, 20.0]
    points = {"k": ks, "train_s": [0.05 * k * k for k in ks], "init_s": [0.1 * k for k in ks],
              "model_bytes": [1e4 * k for k in ks],
              "gaussians": {"growing": [4.0 * k * k for k in ks], "level": [40.0 * k for k in ks],
                            "between": [400.0, 800.0, 1600.0 * 2 ** 0.5]}[density],
              "aggregate_s": [0.01 * k * k for k in ks], "aggregate_epochs": [2.0] * 3}
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(profile_document.profile_document(points, "key", {}, {}, 1.0)))
    job = SimpleNamespace(aggregation=SimpleNamespace(epochs=4), edge_mode="aggregate", cloud_mode="aggregate",
                          cloud_epochs=2, configuration={"step_rule": {"kind": rule}})
    system, host, _doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    cloud, edge = system.cloud.aggregate_s, system.edges[0].aggregate_s
    assert host.aggregate_s is not None
    fitted = host.aggregate_s
    assert cloud.at(10) == pytest.approx(fitted.at(10))  # inside the measured counts: the fit (2 of 2 epochs)
    assert edge.at(10) == pytest.approx(2 * fitted.at(10))  # 4 epochs measured at 2
    per_view = fitted.at(20.0) / 20.0
    assert cloud.at(200) == pytest.approx(per_view * 200)  # the cost per view of the largest count
    assert cloud.at(200) < fitted.at(20) + fitted.derivative_at(20.0) * 180  # below the fit's tangent
    assert edge.at(50) == pytest.approx(2 * per_view * 50)
    train = host.train_s
    assert train.at(10) == pytest.approx(0.05 * 100, rel=1e-6)  # inside: the quadratic fit
    tangent, through_origin = 0.05 * 400 + 0.1 * 20 * 20, 0.05 * 400 * 2  # p(20) + p'(20) 20; p(20) / 20 per image
    if rule == "per_image" and density == "growing":
        assert train.at(40) == pytest.approx(tangent, rel=1e-6) and train.at(40) < 0.05 * 1600
    elif rule == "per_image" and density == "level":
        assert train.at(40) == pytest.approx(through_origin, rel=1e-6)
    elif rule == "per_image":  # per image 40 -> 40 * 2 ** 0.5 over 10 -> 20 images: halfway
        assert train.at(40) == pytest.approx((tangent + through_origin) / 2, rel=1e-6)
    else:
        assert train.at(40) == pytest.approx(train.at(20)) and train.at(400) == pytest.approx(train.at(20))
        assert cloud.at(200) == pytest.approx(per_view * 200)  # the aggregation is the same under either rule
    device = system.edges[0].devices[0]
    assert device.cls.train_s.at(40) == pytest.approx(train.at(40) / device.cls.speed, rel=1e-6)


def test_the_copies_beside_a_count_are_seen_by_none_of_its_views(tiny_scene: Path) -> None:
    """What an unseen Gaussian costs a fusion's step is timed with a count's model copied beside it:
    the copies lie in none of the count's views, so the step renders what it rendered before."""
    import torch

    from radiant.data.load import load_scene
    from radiant.gaussians import GaussianModel
    from radiant.render import rasterize

    scene = load_scene(tiny_scene)
    cams = scene.train_cameras[:8]
    model = GaussianModel.from_points(scene.points, np.full((len(scene.points), 3), 0.5))
    beside = fusion_timing.copies_beside(model, cams, scene.up)
    assert len(beside) == len(model) and not torch.equal(beside.means, model.means)
    for cam in cams:
        viewmat = torch.as_tensor(cam.viewmat, dtype=torch.float32)[None]
        K = torch.as_tensor(cam.K, dtype=torch.float32)[None]
        seen = [int((rasterize(m.means, m.quats, torch.exp(m.scales), torch.sigmoid(m.opacities), m.sh0, viewmat, K,
                               cam.width, cam.height, sh_degree=0)[2]["radii"] > 0).all(dim=-1).sum())
                for m in (model, beside)]
        assert seen[0] > 0 and seen[1] == 0, (cam.name, seen)


def test_fusion_adam_reaches_both_tiers_and_the_paper_aggregation(tiny_scene: Path, tiny_system: Path,
                                                                   tmp_path: Path) -> None:
    from radiant.data.load import load_scene
    from radiant.plan.system import load_system
    from radiant.runtime.settings import RoleSettings

    scene, system = load_scene(tiny_scene), load_system(tiny_system)
    for aggregation in ("owned", "paper"):
        for adam in ("dense", "visible"):
            cfg = config(tiny_scene, tiny_system, tmp_path / "run", tmp_path / "cache", fusion_adam=adam,
                         aggregation=aggregation)
            s = RoleSettings(cfg, scene, system, scene.names)
            edge, cloud = s.aggregation(3), s.aggregation(3, tier="cloud")
            assert edge.adam == cloud.adam == adam and edge.paper == cloud.paper == (aggregation == "paper")


def test_departures_name_fallbacks_and_growth_but_not_idle_devices() -> None:
    from radiant.runtime.latency import device_departures

    choice = calibration.ProfileChoice("calibrated", gaussians_per_image=1000.0)
    assert device_departures(choice, 5, "sfm", 5000) == []
    assert device_departures(choice, 5, "checkpoint", 5200) == []
    (fell_back,) = device_departures(choice, 5, "fallback", 5000)
    assert fell_back.startswith("initialisation fell back to points sampled in its cameras' frusta")
    (random,) = device_departures(choice, 5, "random", 5000)
    assert random == "initialised from random points, not by the SfM the profile priced"
    (grew,) = device_departures(choice, 2, "sfm", 9000)
    assert "4.50x the profile's 1000 per image" in grew
    # a device the plan left without images trained nothing: neither a fallback nor a growth
    assert device_departures(choice, 0, "", 0) == []


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["classes"]["host"].update(points=[1, 2]), r"classes\.host\.points: must be a mapping of lists"),
    (lambda d: d["classes"]["host"]["points"].update(gaussians="many"), r"classes\.host\.points\.gaussians: must be a list"),
    (lambda d: d["classes"]["host"]["points"].update(k=[1, "x"]), r"classes\.host\.points\.k\[1\]: must be a finite number"),
    (lambda d: d["classes"]["host"].update(excluded_fallback="none"), r"classes\.host\.excluded_fallback: must be a mapping"),
    (lambda d: d.update(aggregate_growth={"gaussians": 1.0}), r"aggregate_growth: missing owned_per_view"),
    (lambda d: d.update(aggregate_epochs="ten"), r"aggregate_epochs: must be a finite number \(got 'ten'\)"),
    (lambda d: d.update(cloud_aggregate_factor=-1.0), r"cloud_aggregate_factor: must be >= 0"),
    (lambda d: d.update(measured_at="yesterday"), r"measured_at: must be an ISO 8601 time \(got 'yesterday'\)"),
    (lambda d: d.update(measured_at=1798171922), r"measured_at: must be an ISO 8601 time"),
])
def test_a_calibrated_profile_of_a_wrong_shape_names_the_key(tmp_path: Path, change: Any, message: str) -> None:
    doc = {"host": "host", "aggregate_epochs": 10.0, "cloud_aggregate_factor": 1.2,
           "aggregate_growth": {"gaussians": 100.0, "owned_per_view": 5.0, "step_per_gaussian_s": 1e-7},
           "classes": {"host": {"points": {"k": [2.0, 4.0], "train_s": [1.0, 2.0], "gaussians": [10.0, 30.0]},
                                "excluded_fallback": {"k": [], "train_s": []}, "fit_error": {"train_s": {"max": 0.1}}}}}
    path = tmp_path / "p.json"
    profile_document.check_calibrated_fields(doc, path)  # well formed
    change(doc)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: {message}"):
        profile_document.check_calibrated_fields(doc, path)


@pytest.mark.parametrize("fallback_k", [1.0, 4.0])
def test_a_one_image_job_is_priced_with_the_initialisation_its_fallback_measured(
        tiny_system: Path, tmp_path: Path, fallback_k: float) -> None:
    """One image is not triangulated: its device starts from random points at once, which the
    one-image count measured (0.05 s here). The SfM fit, extrapolated, said what two images' SfM
    costs; ARP then balanced a one-camera edge on that (session 25, strecha-herzjesu-P25). A
    fallback inside the fitted counts caps nothing."""

    from radiant.plan import load_system

    ks = [fallback_k, 2.0, 3.0, 6.0] if fallback_k < 2 else [2.0, 3.0, fallback_k, 6.0]
    sfm = [k != fallback_k for k in ks]
    points = {"k": ks, "train_s": [5.0 * k for k in ks],
              "init_s": [0.05 if k == fallback_k else 1.0 + 0.2 * k for k in ks],
              "model_bytes": [1e4 * k for k in ks], "gaussians": [40.0 * k for k in ks],
              "aggregate_s": [0.1 * k for k in ks], "aggregate_epochs": [1.0] * 4, "sfm": sfm}
    path, job = _profile_file(tmp_path, points), _profile_job()
    system, host, _doc = profile_pricing.apply_profile(load_system(tiny_system), path, job)  # type: ignore[arg-type]
    assert host.init_s.at(2) == pytest.approx(1.4, rel=1e-3) and host.init_s.at(6) == pytest.approx(2.2, rel=1e-3)
    device = system.edges[0].devices[1]  # the derived class, at half the speed
    if fallback_k < 2:
        assert host.init_s.at(1) == pytest.approx(0.05)
        assert float(host.init_s(np.array([1.0]))[0]) == pytest.approx(0.05)
        assert device.cls.init_s.at(1) == pytest.approx(0.05 / device.cls.speed)
    else:
        assert host.init_s.at(1) == pytest.approx(1.2, rel=1e-2)
    assert host.init_s.at(0) == pytest.approx(host.init_s.coeffs[0])  # (the cap is for 0 < k < 2 only)


def test_a_profile_fitted_on_fallen_back_counts_says_so(tiny_system: Path, tmp_path: Path) -> None:
    """Where fewer than two counts triangulate every count is fitted, random-point runs included: the
    log and the report say so (they said nothing, and the triangulating devices came in at 0.28x)."""

    from radiant.plan import load_system
    from radiant.runtime.report import profile_line

    ks = [1.0, 2.0, 3.0, 4.0]
    points = {"k": ks, "train_s": [1.0 * k for k in ks], "init_s": [0.0] * 4, "model_bytes": [1e4 * k for k in ks],
              "gaussians": [1000.0 * k for k in ks], "aggregate_s": [0.1 * k for k in ks],
              "aggregate_epochs": [1.0] * 4, "sfm": [False, False, False, True]}
    path, job = _profile_file(tmp_path, points), _profile_job()
    _system, choice = calibration.resolve_profile(str(path), load_system(tiny_system), job, counts=())  # type: ignore[arg-type]
    assert choice.fitted_fallback == (1, 2, 3) and choice.fallback_counts == ()
    warning = calibration.fitted_fallback_warning(choice)
    assert warning is not None and "SfM fell back to random points on the counts [1, 2, 3]" in warning
    line = profile_line({**choice.as_dict(), "source": "calibrated", "share_of_run": 0.1})
    assert "SfM fell back to random points on the counts [1, 2, 3] and they were fitted" in line
    points["sfm"] = [False, True, True, True]  # two or more triangulated: the fallback is left out, no warning
    path = _profile_file(tmp_path, points)
    _system, choice = calibration.resolve_profile(str(path), load_system(tiny_system), job, counts=())  # type: ignore[arg-type]
    assert choice.fitted_fallback == () and calibration.fitted_fallback_warning(choice) is None
