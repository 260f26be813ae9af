"""`radiant experiment paper` on a tiny scene: every baseline runs end to end and produces its figures;
the Fed3DGS-style fusion reads no image; privacy comes from the transport audit; report.json's schema;
a rerun reuses every finished run."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from radiant.experiments.scale import ExperimentScale, ExperimentSettings

TINY_SCALE = ExperimentScale("tiny", downscale=1.0, steps_per_image=4, steps_scaler=1.0, epochs=1,
                             centralized_steps=40, centralized_schedule="short", fusion_epochs=(0, 1))


@pytest.fixture(scope="module")
def tiny_paper(tmp_path_factory: pytest.TempPathFactory, tiny_scene: Path,
               tiny_system: Path) -> tuple[ExperimentSettings, dict, list[str]]:
    from radiant.experiments.paper import run_paper

    root = tmp_path_factory.mktemp("paper")
    settings = ExperimentSettings(scene=tiny_scene, out=root / "out", scale=TINY_SCALE, systems=(str(tiny_system),),
                                  num_threads=2, with_lpips=False, progress=False, profile="assumed")
    log: list[str] = []
    paper = run_paper(settings, log.append)
    return settings, paper, log


@pytest.mark.slow
def test_every_baseline_runs_and_writes_its_figures(tiny_paper) -> None:
    from radiant.aggregate.strategy import FUSION_MODES

    settings, paper, _log = tiny_paper
    out = Path(settings.out)
    methods = {r["method"] for r in paper["quality"]["rows"]}
    assert {"centralized", "radiant", "even", "fed3dgs", "merge-camera"} <= methods
    if "merge-footprint" in FUSION_MODES:
        assert "merge-footprint" in methods
    else:  # a clear error in the outputs, not a stand-in
        assert [m["method"] for m in paper["missing"]] == ["merge-footprint"]
        assert "issue 17" in paper["missing"][0]["reason"]
    for r in paper["quality"]["rows"]:
        assert r["psnr"] is not None and r["psnr"] > 5.0, r["method"]
    for name in ("fig_quality.png", "fig9_latency.png", "gantt_tiny.png", "fig10_partition_tiny.png",
                 "fig13_convergence.png", "fig11_tiny.png", "fig12_tiny.png", "quality.md", "latency.md",
                 "convergence.md", "fusion.md", "paper.json", "report.json", "report.html"):
        assert (out / name).is_file(), name
    scale = settings.scale.name  # a folder shared by two scales says whose figures these are
    assert json.loads((out / "convergence.json").read_text())["settings"]["scale"]["name"] == scale
    assert all(f"scale `{scale}`" in (out / f).read_text() for f in ("convergence.md", "latency.md", "quality.md"))
    lat = {r["method"]: r for r in paper["latency"]["rows"] if r["system"] == "tiny"}
    for m in ("radiant", "even", "fed3dgs"):
        assert lat[m]["emulated_s"] > 0 and lat[m]["predicted_s"] is not None, m
    fed = json.loads(Path(next(r for r in paper["quality"]["rows"] if r["method"] == "fed3dgs")["latency_file"]).read_text())
    ends = [u["end_emulated_s"] for u in fed["updates"]]
    assert ends == sorted(ends) and fed["end_to_end"]["emulated_s"] == pytest.approx(ends[-1])  # one after another


@pytest.mark.slow
def test_privacy_and_scalability_columns_come_from_what_ran(tiny_paper) -> None:
    _settings, paper, _log = tiny_paper
    rows = {r["method"]: r for r in paper["quality"]["rows"]}
    assert rows["radiant"]["privacy"] is True and rows["even"]["privacy"] is True
    assert rows["fed3dgs"]["privacy"] is False  # the cloud received each device's cameras
    assert "device-level camera assignments" in rows["fed3dgs"]["privacy_example"]
    assert rows["centralized"]["privacy"] is False and "carries images" in rows["centralized"]["privacy_example"]
    assert rows["centralized"]["scalability"] is False and rows["fed3dgs"]["scalability"] is True
    # the hierarchy's column needs `experiment scalability`'s result, which a custom scale does not run
    assert rows["radiant"]["scalability"] is False and "not shown" in rows["radiant"]["scalability_reason"]


@pytest.mark.slow
def test_report_json_follows_the_schema_and_html_has_its_images(tiny_paper) -> None:
    from radiant.experiments.paper import check_report

    settings, _paper, _log = tiny_paper
    out = Path(settings.out)
    doc = json.loads((out / "report.json").read_text())
    assert check_report(doc) == []
    assert set(doc) == {"quality", "latency"}
    central = [r for r in doc["quality"] if r["method"] == "centralized"]
    assert len(central) == 1 and central[0]["system"] is None
    assert all(r["system"] == "tiny" for r in doc["quality"] if r["method"] != "centralized")
    page = (out / "report.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert len(srcs) >= 7 and all((out / s).is_file() for s in srcs)
    assert "http://" not in page and "https://" not in page  # opens offline
    assert "(paper)" in page and "emulated" in page and "predicted" in page
    bad = {**doc, "extra": 1}
    assert check_report(bad) and check_report({"quality": [{"method": "x"}], "latency": []})
    wrong = {"quality": [{**doc["quality"][0], "system": "tiny"}], "latency": doc["latency"]}
    assert any("null exactly for centralized" in e for e in check_report(wrong))


@pytest.mark.slow
def test_rerun_reuses_every_finished_run(tiny_paper) -> None:
    from dataclasses import replace

    from radiant.experiments.paper import run_paper

    settings, paper, _log = tiny_paper
    log: list[str] = []
    # on other threads too: they are not part of what is kept (the Fed3DGS-style stage's key held them)
    again = run_paper(replace(settings, num_threads=None if settings.num_threads else 1), log.append)
    assert not any(line.endswith(": running") for line in log), log
    assert any("reusing the finished run" in line for line in log)
    assert [r["psnr"] for r in again["quality"]["rows"]] == [r["psnr"] for r in paper["quality"]["rows"]]


@pytest.mark.slow
def test_a_stage_that_fuses_another_runs_devices_is_redone_when_that_run_was(tiny_paper) -> None:
    import json

    from radiant.experiments.paper import run_paper

    settings, paper, _log = tiny_paper
    system_dir = next(p for p in (Path(settings.out) / "runs").iterdir() if (p / "radiant" / "result.json").is_file())
    kept = system_dir / "radiant" / "result.json"
    doc = json.loads(kept.read_text())
    doc["result"]["redone"] = True  # as if the radiant run had been redone (on another plan, other devices)
    kept.write_text(json.dumps(doc))
    log: list[str] = []
    run_paper(settings, log.append)
    ran = {line.rsplit(" ", 2)[-2].rstrip(":") for line in log if line.endswith(": running")}
    assert {"merge-camera", "merge-footprint", "aggregate-0"} <= ran, log  # they fuse the radiant run's devices
    assert not {"radiant", "even", "fed3dgs"} & ran, log  # fed3dgs fuses the even run's, unchanged


def _blob(n: int, offset: float, seed: int):
    from radiant.gaussians import GaussianModel

    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 4.0 - 2.0
    means[:, 0] += offset
    means[:, 2] = 0.0
    return GaussianModel(means=means, scales=torch.full((n, 3), -1.5), quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
                         opacities=torch.full((n,), 2.0), sh0=torch.rand(n, 1, 3, generator=g), shN=torch.zeros(n, 15, 3))


def _cameras(xs: list[float]):
    from radiant.data.camera import Camera

    K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    cams = []
    for i, x in enumerate(xs):  # looking straight down (+z world is up) from 6 units
        V = np.eye(4)
        V[:3, :3] = np.diag([1.0, -1.0, -1.0])
        V[:3, 3] = -V[:3, :3] @ np.array([x, 0.0, 6.0])
        cams.append(Camera(f"c{i}.png", K, V, 32, 24))
    return tuple(cams)


def test_fed3dgs_fusion_touches_no_image(monkeypatch: pytest.MonkeyPatch) -> None:
    import PIL.Image

    from radiant.aggregate.retrain import AggregationPart
    from radiant.data.images import ImageLoader
    from radiant.experiments.baselines.fed3dgs import Fed3DGSConfig, SequentialFusion

    def no_images(*_a, **_k):
        raise AssertionError("the Fed3DGS-style fusion opened an image")

    monkeypatch.setattr(ImageLoader, "load", no_images)
    monkeypatch.setattr(ImageLoader, "load_uint8", no_images)
    monkeypatch.setattr(PIL.Image, "open", no_images)
    fusion = SequentialFusion(Fed3DGSConfig(epochs=1, num_threads=1))
    a = AggregationPart("d0", _blob(200, -1.0, 0), _cameras([-2.0, -1.0]))
    b = AggregationPart("d1", _blob(200, 1.0, 1), _cameras([1.0, 2.0]))
    first = fusion.add(a)
    assert first.gaussians_out == 200 and fusion.model is not None and len(fusion.model) == 200
    rec = fusion.add(b)
    assert rec.visible > 0 and rec.global_views > 0 and rec.local_views == 2
    assert 0 < rec.gaussians_out <= 400 and len(fusion.model) == rec.gaussians_out
    assert [c.name for c in fusion.cameras] == ["c0.png", "c1.png", "c0.png", "c1.png"]


def test_audit_of_device_models_sent_to_the_cloud_gives_privacy_no() -> None:
    from radiant.experiments.columns import privacy_of
    from radiant.runtime.messages import DeviceResult
    from radiant.runtime.transport import Link, Transport

    t = Transport({"d0": "device", "cloud": "cloud", "e": "edge"}, {("d0", "cloud"): Link(1e6), ("d0", "e"): Link(1e6)})
    msg = DeviceResult("d0", "e", _blob(10, 0.0, 2), _cameras([0.0]), 1.0, 2.0)
    t.send("d0", "e", msg)
    assert privacy_of(t.audit().as_dict()) is True  # device -> edge is the hierarchy's own path
    t.send("d0", "cloud", msg)
    audit = t.audit().as_dict()
    assert privacy_of(audit) is False and "device-level camera assignments" in audit["violations"][0]


@pytest.mark.slow
def test_experiment_fusion_reports_both_merges(tiny_paper, tmp_path: Path) -> None:
    from radiant.aggregate.strategy import FUSION_MODES
    from radiant.experiments.fusion import run_fusion
    from radiant.runtime.config import RunConfig

    settings, _paper, _log = tiny_paper
    cfg = RunConfig(scene=settings.scene, system=Path(settings.systems[0]), out=tmp_path / "fusion", iters=60,
                    schedule="short", num_threads=2, with_lpips=False, progress=False, profile="assumed")
    result = run_fusion(cfg, [0, 1], centralized=False, log=lambda _m: None)
    assert "merge-footprint" in FUSION_MODES and result["missing"] == []
    for method in ("merge", "merge_footprint", "aggregate"):
        assert np.isfinite(result[method]["psnr"]) and np.isfinite(result[method]["boundary_psnr"]), method
    gains = result["gains"]
    assert gains["aggregate_minus_merge_psnr"] == pytest.approx(result["aggregate"]["psnr"] - result["merge"]["psnr"])
    assert gains["aggregate_minus_merge_footprint_boundary_psnr"] == pytest.approx(
        result["aggregate"]["boundary_psnr"] - result["merge_footprint"]["boundary_psnr"])
    assert json.loads((tmp_path / "fusion" / "fusion.json").read_text())["gains"] == pytest.approx(gains)
    assert "Merge (footprints)" in (tmp_path / "fusion" / "fusion.md").read_text()


def test_the_reproduce_commands_parse_and_keep_the_options_that_change_the_runs(tmp_path: Path) -> None:
    """report.html's commands: every one is accepted by the command line (the other experiments have
    no --jobs), and each carries the options that enter the kept runs' keys, so it reuses them."""
    import shlex

    from radiant.cli import build_parser
    from radiant.experiments.paper import reproduce_commands
    from radiant.experiments.scale import QUICK_SCALE

    s = ExperimentSettings(scene=tmp_path / "my scene", out=tmp_path / "o", scale=QUICK_SCALE, seed=3,
                           with_lpips=False, profile="assumed", backend="torch", jobs=2, num_threads=1)
    cmds = reproduce_commands(s, None)
    assert [c.split()[2] for c in cmds] == ["paper", "quality", "latency", "convergence"]
    for cmd in cmds:
        args = build_parser().parse_args(shlex.split(cmd)[1:])  # (exits on an option it does not take)
        assert (args.seed, args.profile, args.backend, args.no_lpips, args.threads, args.quick) == (
            3, "assumed", "torch", True, 1, True), cmd
        assert args.scene == str(tmp_path / "my scene")
    assert "--jobs 2" in cmds[0] and not any("--jobs" in c for c in cmds[1:])
    plain = reproduce_commands(ExperimentSettings(scene=tmp_path, out=tmp_path / "o", scale=QUICK_SCALE), None)
    assert not any(opt in c for c in plain for opt in ("--seed", "--profile", "--backend", "--no-lpips", "--threads"))


def test_the_report_counts_the_lanes_runs_as_computed_and_names_systems_with_underscores() -> None:
    """With --jobs the lanes train the runs and the report's pass finds them kept: the report said
    they were reused from an earlier invocation. And a system file named `my_system` was captioned
    "system"."""
    from radiant.experiments.paper import merged_stages
    from radiant.experiments.report_html import _stage_line, _system_of

    final = {"system1": {"radiant": "reused", "even": "reused", "centralized-scored": "ran"}}
    lanes = {"system1": {"radiant": "ran", "even": "reused", "merge-camera": "ran"}}
    merged = merged_stages(final, lanes)
    assert merged == {"system1": {"radiant": "ran", "even": "reused", "centralized-scored": "ran",
                                  "merge-camera": "ran"}}
    line = _stage_line(merged)
    assert "system1 radiant" in line and "system1 merge-camera" in line and "1 finished runs reused" in line
    assert _system_of("gantt_my_system.png") == "my_system" and _system_of("fig10_partition_system2.png") == "system2"
