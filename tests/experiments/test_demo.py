"""`radiant demo` end to end at toy sizes: every output file, the merge-vs-aggregate comparison."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_demo_writes_report_with_comparison(tmp_path: Path) -> None:
    from radiant.cli import main

    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--cameras", "16", "--steps-per-image", "10", "--epochs", "1",
               "--downscale", "4", "--threads", "2", "--no-progress", "--executor", "local"])
    # (the Ray path of the same pipeline is tested on a multi-node cluster in tests/runtime/test_ray_run.py;
    # a Ray instance another test left running in this process would not offer System 2's resources)
    assert rc == 0
    for name in ("report.md", "metrics.json", "latency.json", "plan.json", "global.ply", "plan.png", "latency.png"):
        assert (out / name).exists(), name
    m = json.loads((out / "metrics.json").read_text())
    cmp = m["comparison"]
    assert set(cmp) >= {"merge", "aggregate"}
    assert cmp["aggregate"]["gaussians"] == m["gaussians"]
    report = (out / "report.md").read_text()
    assert "Merge against aggregate" in report and "Privacy audit" in report


def test_demo_cli_rejects_bad_sizes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    for bad, message in ((["--steps-per-image", "0"], "--steps-per-image must be at least 1"),
                         (["--steps-scaler", "0"], "--steps-scaler must be positive"),
                         (["--cameras", "8"], "--cameras must be at least 16")):
        assert main(["demo", "--out", str(tmp_path / "x"), *bad]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_demo_trains_every_device_by_its_share(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo runs radiant run's per-image step rule at its defaults (a mean System 2 share ~2,000 steps)."""
    from radiant.experiments import demo

    seen: list = []

    class Stop(Exception):
        pass

    def fake_executor(cfg, log):
        seen.append(cfg)
        raise Stop

    monkeypatch.setattr(demo, "make_executor", fake_executor)
    monkeypatch.setattr("radiant.data.synth.make_synthetic_scene", lambda out, **kw: out)
    with pytest.raises(Stop):
        demo.run_demo(tmp_path / "d", progress=False)
    cfg = seen[0]
    assert cfg.step_rule == "per_image" and cfg.steps_per_image == demo.DEMO_STEPS_PER_IMAGE
    # the mean share of the demo's scene and system (105 training images over 9 devices today), derived
    from radiant.data.synth import held_out_views, plan_survey
    from radiant.plan import load_system
    from radiant.plan.system import resolve_system_path

    train = demo.DEMO_CAMERAS - len(held_out_views(plan_survey(demo.DEMO_CAMERAS, 160, 120)))
    devices = sum(len(e.devices) for e in load_system(resolve_system_path("system2")).edges)
    assert round(cfg.steps_per_image * cfg.steps_scaler * train / devices) >= 1_900


def test_a_demo_rerun_with_another_scene_makes_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo's scene is kept for a rerun with the same --cameras and --seed, and made again for
    others (it was kept, and reported as the scene asked for)."""
    import radiant.data.synth as synth
    from radiant.data.synth import made_with, make_synthetic_scene
    from radiant.experiments import demo

    scene = tmp_path / "demo" / "scene"
    assert made_with(scene) is None
    make_synthetic_scene(scene, cameras=16, seed=0, width=16, height=16, points=100, supersample=1)
    assert made_with(scene) == (16, 0)

    class Stop(Exception):
        pass

    def no_run(cfg, log):  # type: ignore[no-untyped-def]
        raise Stop

    made: list[dict] = []
    monkeypatch.setattr(demo, "make_executor", no_run)
    monkeypatch.setattr(synth, "make_synthetic_scene", lambda out, **kw: made.append(kw) or out)
    for cameras, seed in ((16, 0), (24, 0), (16, 1)):  # the demo run itself, up to its executor
        with pytest.raises(Stop):
            demo.run_demo(tmp_path / "demo", cameras=cameras, seed=seed, progress=False, log=lambda m: None)
    assert [(kw["cameras"], kw["seed"]) for kw in made] == [(24, 0), (16, 1)]  # the same one kept, others made
    (scene / "scene.json").write_text("{damaged")
    assert made_with(scene) is None  # made again, as for no scene
