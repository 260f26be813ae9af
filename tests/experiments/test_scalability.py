"""The scalability experiment: its figures and checks, and the experiment run end to end at a tiny size
(the extension pipeline itself: tests/runtime/test_run_extend.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from radiant.experiments.scalability import system_files
from radiant.experiments.scalability_report import (
    paired_difference,
    quality_checks_met,
    report_lines,
    scalability_figures,
)


def area(psnr: float | None, n: int = 3) -> dict:
    return {"psnr": psnr, "ssim": 0.9, "lpips": None, "n_views": n}


def metrics(old: float, new: float, seam: float, before_old: float | None = None) -> dict:
    doc = {"overall": area(20.0, 9), "old_area": area(old), "new_area": area(new), "seam": area(seam)}
    if before_old is not None:
        doc["before_extension"] = {"overall": area(19.0, 9), "old_area": area(before_old), "new_area": area(None),
                                   "seam": area(None)}
    return doc


def latency(s: float) -> dict:
    return {"end_to_end": {"emulated_s": s}}


def test_figures_and_checks() -> None:
    doc = scalability_figures(metrics(25.05, 24.0, 23.8, before_old=25.0), metrics(25.2, 24.3, 23.5),
                              latency(30.0), latency(100.0))
    assert doc["old_area"]["change_db"] == pytest.approx(0.05)
    assert doc["old_area"]["met"] is True
    assert doc["new_area"]["gap_db"] == pytest.approx(-0.3)
    assert doc["new_area"]["met"] is True
    assert doc["seam_views"]["gap_db"] == pytest.approx(0.3)
    assert doc["latency"]["ratio"] == pytest.approx(0.3)
    assert doc["latency"]["met"] is True
    assert quality_checks_met(doc)


@pytest.mark.parametrize(("old", "new", "seam", "failed"), [(24.8, 24.0, 23.8, "old_area"),
                                                            (25.0, 23.4, 23.8, "new_area"),
                                                            (25.0, 24.0, 22.9, "seam_views")])
def test_a_failed_check_is_reported(old: float, new: float, seam: float, failed: str) -> None:
    """Each quality check fails alone (the latency met), and the report's row of that check, only,
    says so."""
    doc = scalability_figures(metrics(old, new, seam, before_old=25.0), metrics(25.2, 24.0, 23.5),
                              latency(30.0), latency(100.0))
    assert not quality_checks_met(doc)
    assert doc["latency"]["met"] is True
    assert {k: doc[k]["met"] for k in ("old_area", "new_area", "seam_views")} == {
        k: k != failed for k in ("old_area", "new_area", "seam_views")}
    doc.update(config={"cameras": 64, "fraction": 0.5, "steps_scaler": 0.015, "downscale": 2.0, "epochs": 1,
                       "profile": "assumed"}, seconds=1.0)
    lines = report_lines(doc)
    missed = [line for line in lines if "**not met**" in line]
    assert len(missed) == 1 and "plans.png" in "\n".join(lines)
    label = {"old_area": "old area", "new_area": "new area", "seam_views": "seam"}[failed]
    assert label in missed[0].lower(), missed[0]


def test_no_views_in_an_area_is_not_a_pass() -> None:
    doc = scalability_figures(metrics(25.0, 24.0, 23.8, before_old=25.0), {**metrics(25.0, 24.0, 23.0),
                              "seam": area(None, 0)}, latency(30.0), latency(100.0))
    assert doc["seam_views"]["met"] is None
    assert not quality_checks_met(doc)


def test_system_files_share_the_old_edges(tmp_path: Path) -> None:
    from radiant.plan import load_system

    for new_edges, names in ((1, ["east"]), (2, ["east-1", "east-2"]), (3, ["east-1", "east-2", "east-3"])):
        base, extended = system_files(epochs=2, new_edges=new_edges)
        assert extended.startswith(base)
        (tmp_path / "b.yaml").write_text(base)
        (tmp_path / "e.yaml").write_text(extended)
        b, e = load_system(tmp_path / "b.yaml"), load_system(tmp_path / "e.yaml")
        assert [x.name for x in b.edges] == ["west", "centre"]
        assert [x.name for x in e.edges] == ["west", "centre", *names]
        assert all(len(x.devices) == 2 for x in e.edges)
        assert len({d.name for x in e.edges for d in x.devices}) == 2 * len(e.edges)
    with pytest.raises(ValueError, match="at least one edge"):
        system_files(epochs=2, new_edges=0)


def test_cli_rejects_bad_sizes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    for bad, message in ((["--cameras", "2"], "--cameras must be at least 8"),
                         (["--fraction", "0"], "--fraction must be positive"),
                         (["--epochs", "-1"], "--epochs must be at least 0"),
                         (["--new-edges", "0"], "--new-edges must be at least 1"),
                         (["--fraction", "10"], "--fraction must be at most 4"),  # (after rendering the base)
                         (["--profile", str(tmp_path / "nope.json")], "no such profiles file")):
        assert main(["experiment", "scalability", "--out", str(tmp_path / "x"), *bad]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_comparisons_refuse_their_inputs_before_any_work_or_folder(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A missing profile started the centralized training; a CSV scene was reported as a missing
    folder after the first system had started; each left an empty output folder."""
    from radiant.cli import main

    scene = tmp_path / "scene"
    scene.mkdir()
    csv = tmp_path / "cams.csv"
    csv.write_text("a,0,0\n")
    (tmp_path / "afile").write_text("x")
    from radiant.plan.system import resolve_system_path

    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "system1.yaml").write_text(resolve_system_path("system1").read_text())
    for name, options, message in (
            ("quality", ["--scene", str(scene), "--profile", "nope.json"], "--profile nope.json: no such profiles file"),
            ("convergence", ["--scene", str(csv)], "is a file; give a scene folder"),
            ("latency", ["--scene", str(tmp_path / "missing")], "no such scene folder"),
            ("paper", ["--scene", str(scene), "--systems", "system1,system9"], "system file system9 not found"),
            ("paper", ["--scene", str(scene), "--systems", f"system1,{tmp_path / 'other' / 'system1.yaml'}"],
             "--systems: two systems named system1 (their runs would share OUT/runs/system1)"),
            ("quality", ["--scene", str(scene), "--threads", "0"], "--threads must be positive"),
            ("paper", ["--scene", str(scene)], f"{scene}: no scene found"),  # a folder that holds no scene
            ("quality", ["--scene", str(scene), "--profile", str(csv)], f"{csv}: not valid JSON")):
        assert main(["experiment", name, *options, "--out", str(tmp_path / "x")]) == 2
        assert message in capsys.readouterr().err, (name, options)
    assert main(["experiment", "latency", "--scene", str(scene), "--out", str(tmp_path / "afile")]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["experiment", "fusion", "--scene", str(scene), "--system", "system1", "--out", str(tmp_path / "x")]) == 2
    assert f"{scene}: no scene found" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_defaults_reach_the_experiment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from radiant.cli import main
    from radiant.experiments import scalability

    seen: list[scalability.ScalabilityConfig] = []

    def record(out: Path, cfg: scalability.ScalabilityConfig) -> dict:
        seen.append(cfg)
        return {k: {"met": True} for k in ("old_area", "new_area", "seam_views")}

    monkeypatch.setattr(scalability, "run_scalability", record)
    assert main(["experiment", "scalability", "--out", str(tmp_path / "a")]) == 0
    assert main(["experiment", "scalability", "--out", str(tmp_path / "b"), "--quick", "--cameras", "40"]) == 0
    assert seen[0] == scalability.ScalabilityConfig(with_lpips=True)
    assert seen[1].cameras == 40 and seen[1].steps_scaler == scalability.QUICK.steps_scaler


def test_the_table_column_follows_the_experiment_result(tmp_path: Path) -> None:
    from radiant.experiments.columns import scalability_evidence, scalability_of
    from radiant.runtime.store import write_json

    evidence = scalability_evidence(tmp_path)
    assert scalability_of("radiant", evidence)[0] is False  # not run here
    met = scalability_figures(metrics(25.05, 24.0, 23.8, before_old=25.0), metrics(25.2, 24.3, 23.5),
                              latency(30.0), latency(100.0))
    evidence.parent.mkdir(parents=True)
    write_json(evidence, met)
    scal, why = scalability_of("radiant", evidence)
    assert scal is True and "old area +0.05 dB" in why
    failed = scalability_figures(metrics(24.5, 24.0, 23.8, before_old=25.0), metrics(25.2, 24.3, 23.5),
                                 latency(30.0), latency(100.0))
    write_json(evidence, failed)
    scal, why = scalability_of("even", evidence)
    assert scal is False and "missed its quality checks" in why
    evidence.write_text("{}")
    assert scalability_of("radiant", evidence)[0] is False
    assert scalability_of("centralized", evidence)[0] is False


def test_runs_use_the_per_image_step_rule_and_one_profile(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from radiant.experiments.scalability import QUICK, ScalabilityConfig, _run_config, shared_profile

    cfg = ScalabilityConfig()
    rc = _run_config(cfg, tmp_path, tmp_path / "s.yaml", tmp_path / "o")
    assert rc.step_rule == "per_image" and rc.steps_per_image * rc.steps_scaler == 100
    assert rc.step_rule_of().iters_for(19) == 1900  # the mean device of the default size: ~2,000 steps
    assert _run_config(QUICK, tmp_path, tmp_path / "s.yaml", tmp_path / "o").steps_scaler == pytest.approx(0.3)
    # the base run calibrates; the other two plans read its profiles file
    assert shared_profile(cfg, SimpleNamespace(path="/cache/p.json")) == "/cache/p.json"
    assert shared_profile(ScalabilityConfig(profile="assumed"), SimpleNamespace(path="sys.yaml")) == "assumed"
    assert _run_config(cfg, tmp_path, tmp_path / "s.yaml", tmp_path / "o", "/cache/p.json").profile == "/cache/p.json"


def test_work_figures_sum_the_devices() -> None:
    from radiant.experiments.scalability_report import per_view, work_figures

    def dev(k: int, init: float, train: float, speed: float, total: float) -> dict:
        return {"cameras": k, "steps": 100 * k, "speed": speed, "total": {"emulated_s": total},
                "stages": {"init": {"emulated_s": init}, "train": {"emulated_s": train}, "upload": {"emulated_s": 1.0}}}

    ext = {"devices": {"a": dev(10, 1.0, 9.0, 1.0, 11.0), "b": dev(4, 1.0, 9.0, 0.5, 11.0)},
           "cloud": {"stages": {"aggregate": {"emulated_s": 3.0}}}, "end_to_end": {"emulated_s": 20.0}}
    full = {"devices": {"a": dev(20, 1.0, 19.0, 1.0, 21.0), "b": dev(8, 1.0, 19.0, 0.5, 21.0)},
            "cloud": {"stages": {"aggregate": {"emulated_s": 5.0}}}, "end_to_end": {"emulated_s": 40.0}}
    w = work_figures(ext, full)
    assert w["extension"]["images"] == 14 and w["full_run"]["steps"] == 2800
    assert w["extension"]["device_cpu_s"] == pytest.approx(10.0 + 5.0)  # emulated x speed: this host's CPU
    assert w["full_run"]["device_cpu_s"] == pytest.approx(20.0 + 10.0)
    assert w["device_cpu_saved_s"] == pytest.approx(15.0) and w["device_cpu_ratio"] == pytest.approx(0.5)
    assert w["extension"]["cloud_aggregate_emulated_s"] == 3.0
    rows = per_view({"views": [{"name": "v1", "psnr": 20.0}]}, {"views": [{"name": "v1", "psnr": 21.0}]},
                    {"new_area": ["v1"], "seam": []})
    assert rows == [{"name": "v1", "group": "new_area", "extension_psnr": 20.0, "full_run_psnr": 21.0}]


def test_the_paper_step_is_kept_and_reused_until_its_sizes_change(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """`experiment paper`'s scalability step (a stand-in for the experiment itself, which the
    tests above and the quick runs exercise): a rerun reads the kept result; other sizes run again;
    the threads are passed on but are not part of what is kept."""
    from dataclasses import replace

    from radiant.experiments import scalability
    from radiant.experiments.scale import QUICK_SCALE, ExperimentSettings

    calls: list[scalability.ScalabilityConfig] = []

    def fake(out: Path, cfg: scalability.ScalabilityConfig, log) -> dict:
        calls.append(cfg)
        return {"old_area": {"met": True}, "cameras": cfg.cameras}

    monkeypatch.setattr(scalability, "run_scalability", fake)
    s = ExperimentSettings(scene=tmp_path, out=tmp_path / "out", scale=QUICK_SCALE, num_threads=1,
                           profile="assumed", backend="torch")
    log: list[str] = []
    first = scalability.run_for_paper(s, log.append)
    assert first == scalability.run_for_paper(replace(s, num_threads=2), log.append)
    assert len(calls) == 1 and calls[0].num_threads == 1 and calls[0].cameras == scalability.QUICK.cameras
    assert (calls[0].profile, calls[0].backend) == ("assumed", "torch")  # the paper's, not calibrate and auto
    assert any("reusing the finished experiment" in m for m in log)
    scalability.run_for_paper(replace(s, seed=1), log.append)  # another seed: run again
    assert len(calls) == 2


def test_paired_difference_and_its_interval_in_the_report() -> None:
    rows = [{"name": f"v{i}", "group": "new_area", "extension_psnr": 24.0 + d, "full_run_psnr": 24.0}
            for i, d in enumerate([-1.0, 0.0, -0.5, 0.5])]
    rows += [{"name": "s0", "group": "seam", "extension_psnr": 22.0, "full_run_psnr": 21.0},
             {"name": "s1", "group": "seam", "extension_psnr": None, "full_run_psnr": 21.0}]
    d = paired_difference(rows, "new_area")
    assert d["n_views"] == 4 and d["mean_db"] == pytest.approx(-0.25)
    # t(0.975, 3) = 3.182, sd of (-1, 0, -0.5, 0.5) = 0.6455: half-width 3.182 * 0.6455 / 2 = 1.027
    assert d["ci95_db"] == pytest.approx([-1.277, 0.777], abs=1e-3)
    one = paired_difference(rows, "seam")
    assert one == {"n_views": 1, "mean_db": pytest.approx(1.0), "ci95_db": None}
    assert paired_difference(rows, "old_area") == {"n_views": 0, "mean_db": None, "ci95_db": None}
    doc = scalability_figures(metrics(25.0, 23.75, 22.0, before_old=25.0), metrics(25.0, 24.0, 21.0),
                              latency(30.0), latency(100.0))
    doc["new_area"]["per_view_difference"], doc["seam_views"]["per_view_difference"] = d, one
    doc.update(config={"cameras": 64, "fraction": 0.5, "steps_scaler": 0.015, "downscale": 2.0, "epochs": 1,
                       "profile": "assumed"}, seconds=1.0)
    text = "\n".join(report_lines(doc))
    assert "new area -0.25 dB (95 % interval -1.28 to +0.78 dB) on 4 views" in text
    assert "seam +1.00 dB on 1 view." in text


@pytest.mark.slow
def test_the_experiment_runs_end_to_end_and_its_figures_are_its_runs(tmp_path: Path) -> None:
    """`run_scalability` itself (the tests above feed its parts made-up figures): the base run, the
    extension and the full run at a tiny size, and every figure it writes read back from those runs'
    own files: the per-view PSNRs are the extension's and the full run's metrics.json views, the
    latency ratio their latency.json end to end."""
    import json

    from radiant.experiments.scalability import ScalabilityConfig, run_scalability

    out = tmp_path / "scal"
    cfg = ScalabilityConfig(cameras=24, steps_per_image=10, downscale=4.0, epochs=1, profile="assumed",
                            num_threads=1)
    doc = run_scalability(out, cfg, log=lambda m: None)
    for name in ("scalability.json", "scalability.md", "plans.png", "base_run/global.ply", "extension/global.ply",
                 "full_run/global.ply"):
        assert (out / name).is_file(), name
    assert json.loads((out / "scalability.json").read_text()) == json.loads(json.dumps(doc))
    runs = {k: json.loads((out / k / "metrics.json").read_text()) for k in ("extension", "full_run")}
    views = {k: {v["name"]: v["psnr"] for v in m["views"]} for k, m in runs.items()}
    groups = {"old_area": "old_area", "new_area": "new_area", "seam": "seam_views"}
    assert len(doc["per_view"]) == sum(doc[g]["n_views"] for g in groups.values())
    assert {r["group"] for r in doc["per_view"]} == set(groups) and doc["new_area"]["n_views"] > 0
    for row in doc["per_view"]:  # the full run's model scored view for view as its own run scored it
        assert row["extension_psnr"] == pytest.approx(views["extension"][row["name"]], abs=1e-9)
        assert row["full_run_psnr"] == pytest.approx(views["full_run"][row["name"]], abs=1e-9)
    for group, key in groups.items():
        mine = [r["extension_psnr"] for r in doc["per_view"] if r["group"] == group]
        assert len(mine) == doc[key]["n_views"]
    assert doc["old_area"]["after_psnr"] == pytest.approx(runs["extension"]["old_area"]["psnr"])
    assert doc["old_area"]["before_psnr"] == pytest.approx(runs["extension"]["before_extension"]["old_area"]["psnr"])
    e2e = {k: json.loads((out / k / "latency.json").read_text())["end_to_end"]["emulated_s"]
           for k in ("extension", "full_run")}
    assert doc["latency"]["ratio"] == pytest.approx(e2e["extension"] / e2e["full_run"])
    assert doc["latency"]["met"] is (doc["latency"]["ratio"] <= 0.4)
    (row,) = [line for line in (out / "scalability.md").read_text().splitlines()
              if line.startswith("| latency.json `end_to_end.emulated_s` |")]
    assert f"| {100 * doc['latency']['ratio']:.0f} % |" in row



def test_a_kept_base_survey_of_other_cameras_or_seed_is_made_again(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The base survey and its extension are kept for a rerun of the same sizes, and made again for
    others: a quick run's 64-camera survey served a following default-size run of 120."""
    import radiant.data.synth as synth
    import radiant.data.synth.extend as extend
    from radiant.data.synth import make_synthetic_scene
    from radiant.experiments.scalability import ScalabilityConfig, _scenes

    out = tmp_path / "scal"
    make_synthetic_scene(out / "base_scene", cameras=16, seed=0, width=16, height=16, points=60, supersample=1)
    extend.extend_synthetic_scene(out / "base_scene", out / "extended_scene", fraction=0.5, test_every=4,
                                  test_between=True)
    made: list[tuple[str, dict]] = []
    monkeypatch.setattr(synth, "make_synthetic_scene", lambda path, **kw: made.append(("base", kw)))
    monkeypatch.setattr(extend, "extend_synthetic_scene", lambda base, path, **kw: made.append(("ext", kw)))
    _scenes(out, ScalabilityConfig(cameras=16, seed=0), lambda m: None)
    assert made == []  # the same sizes: both kept
    _scenes(out, ScalabilityConfig(cameras=24, seed=0), lambda m: None)
    _scenes(out, ScalabilityConfig(cameras=16, seed=3), lambda m: None)
    assert [(what, kw.get("cameras"), kw.get("seed")) for what, kw in made] == [
        ("base", 24, 0), ("ext", None, None), ("base", 16, 3), ("ext", None, None)]
