"""radiant extend on a tiny scene: a finished run grown by a new area east of it (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch

from radiant.runtime.config import RunConfig

FEW_STEPS = dict(iters=30, steps_scaler=1.0, train_overrides={"densify_start": 10, "densify_every": 10,
                                                              "densify_stop": 20, "sh_increase_every": 10})

NEW_EDGES = """
  - name: ec
    position_frac: [0.5, 0.3]
    uplink: 1.0e6
    aggregate_s: [1.0, 0.2]
    devices:
      - {name: ec-d0, class: fast, uplink: 5.0e5}
  - name: ed
    position_frac: [0.5, 0.7]
    uplink: 1.0e6
    aggregate_s: [1.0, 0.2]
    devices:
      - {name: ed-d0, class: fast, uplink: 5.0e5}
"""


def config(scene: Path, system: Path, out: Path) -> RunConfig:
    return RunConfig(scene=scene, system=system, out=out, with_lpips=False, progress=False, num_threads=2,
                     profile="assumed", epochs=1, sfm_overrides={"fallback_points": 400, "max_features": 512},
                     **FEW_STEPS)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def extension(tiny_scene: Path, tiny_system: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    from radiant.data.images import ImageLoader
    from radiant.data.synth.extend import extend_synthetic_scene
    from radiant.runtime.executor import LocalExecutor
    from radiant.runtime.extend import ExtensionPipeline

    root = tmp_path_factory.mktemp("extend")
    scene = extend_synthetic_scene(tiny_scene, root / "scene", fraction=0.5)
    system = root / "system.yaml"
    system.write_text(tiny_system.read_text() + NEW_EDGES)
    base_run = root / "base_run"
    LocalExecutor(config(tiny_scene, tiny_system, base_run), log=lambda m: None).run()
    pipe = ExtensionPipeline(config(scene, system, root / "new_run"), base_run, log=lambda m: None)
    real = pipe.seam_fusion
    reads: list[str] = []

    def seam_fusion_without_images(*a, **k):
        def refuse(self, name):
            reads.append(name)
            raise AssertionError(f"the cloud read an image ({name})")

        with pytest.MonkeyPatch.context() as m:
            m.setattr(ImageLoader, "load", refuse)
            m.setattr(ImageLoader, "load_uint8", refuse)
            return real(*a, **k)

    pipe.seam_fusion = seam_fusion_without_images  # type: ignore[method-assign]
    pipe.run()
    return {"scene": scene, "system": system, "base_run": base_run, "run": root / "new_run", "pipe": pipe,
            "reads": reads}


@pytest.mark.slow
def test_old_gaussians_outside_the_margin_are_bit_identical(extension: dict) -> None:
    from radiant.aggregate.merge import region_mask
    from radiant.gaussians.ply import load_ply

    pipe = extension["pipe"]
    old = load_ply(extension["base_run"] / "global.ply")
    new = load_ply(extension["run"] / "global.ply")
    outside = ~region_mask(old, pipe.zone, pipe.up)
    assert 0 < outside.sum() < len(old), "the test needs Gaussians on both sides of the margin"
    kept = old.select(torch.as_tensor(outside))
    head = new.select(torch.arange(len(kept)))
    for name, t in kept.tensors().items():
        assert torch.equal(t, head.tensors()[name]), name
    assert pipe.margin > 0 and extension["reads"] == []


@pytest.mark.slow
def test_new_regions_do_not_overlap_old_ones_and_cover_every_new_camera(extension: dict) -> None:
    from radiant.aggregate.regions import polygon_from_ring
    from radiant.data import load_scene

    plan = json.loads((extension["run"] / "plan.json").read_text())
    old_plan = json.loads((extension["base_run"] / "plan.json").read_text())
    regions = {r["edge"]: (r["new"], shapely.union_all([polygon_from_ring(p[0]) for p in r["parts"]]))
               for r in plan["regions"]}
    assert {e for e, (new, _) in regions.items() if not new} == {"ea", "eb"}
    assert {e for e, (new, _) in regions.items() if new} == {"ec", "ed"}
    for r_old in old_plan["regions"]:  # old regions keep their polygons and owners
        r = next(r for r in plan["regions"] if r["edge"] == r_old["edge"])
        assert r["polygon"] == r_old["polygon"] and r["cameras"] == r_old["cameras"]
    old_union = shapely.union_all([g for new, g in regions.values() if not new])
    new_union = shapely.union_all([g for new, g in regions.values() if new])
    assert old_union.intersection(new_union).area <= 1e-9 * new_union.area
    scene = load_scene(extension["scene"])
    old_names = {c for r in old_plan["regions"] for c in r["cameras"]}
    new_train = [c for c in scene.train_cameras if c.name not in old_names]
    xy = scene.ground_xy(new_train)
    assert len(new_train) > 0 and shapely.intersects_xy(new_union, xy[:, 0], xy[:, 1]).all()
    metrics = json.loads((extension["run"] / "metrics.json").read_text())
    for key in ("overall", "old_area", "new_area", "seam"):
        assert set(metrics[key]) >= {"psnr", "ssim", "lpips", "n_views"}
    assert metrics["old_area"]["n_views"] + metrics["new_area"]["n_views"] + metrics["seam"]["n_views"] \
        == metrics["overall"]["n_views"]
    lat = json.loads((extension["run"] / "latency.json").read_text())
    assert set(lat["devices"]) == {"ec-d0", "ed-d0"} and lat["privacy"]["ok"]
    assert np.isfinite(lat["end_to_end"]["emulated_s"])
    # the new edges' models, as a run writes its edges' (radiant view NEWRUN --model ec)
    assert {p.stem for p in (extension["run"] / "edge_models").glob("*.ply")} == {"ec", "ed"}


@pytest.mark.slow
def test_no_new_edge_or_no_new_camera_is_a_clear_error(extension: dict, tiny_scene: Path, tiny_system: Path,
                                                      tmp_path: Path) -> None:
    from radiant.runtime.extend import ExtensionPipeline
    from radiant.runtime.extend_plan import ExtensionError

    with pytest.raises(ExtensionError, match="adds no edge"):
        ExtensionPipeline(config(extension["scene"], tiny_system, tmp_path / "a"), extension["base_run"]).run()
    with pytest.raises(ExtensionError, match="no new training cameras"):
        ExtensionPipeline(config(tiny_scene, extension["system"], tmp_path / "b"), extension["base_run"]).run()
    with pytest.raises(ExtensionError, match="plan.json"):
        ExtensionPipeline(config(extension["scene"], extension["system"], tmp_path / "c"), tmp_path)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.slow
def test_an_unfinished_run_another_world_or_a_reused_device_name_is_refused_before_any_work(
        extension: dict, tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    """Each was found only after the new devices trained (no global.ply), or not at all (a survey of
    another world whose camera names match; a new edge's device named as an old one)."""
    import shutil

    from radiant.data.synth import make_synthetic_scene
    from radiant.data.synth.extend import extend_synthetic_scene
    from radiant.runtime.extend import ExtensionPipeline
    from radiant.runtime.extend_plan import ExtensionError

    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    shutil.copy(extension["base_run"] / "plan.json", unfinished / "plan.json")
    with pytest.raises(ExtensionError, match="no global.ply: not a finished run"):
        ExtensionPipeline(config(extension["scene"], extension["system"], tmp_path / "a"), unfinished)
    # another world with the same camera names: the tiny scene's layout (conftest), another seed
    other = make_synthetic_scene(tmp_path / "other", seed=2, cameras=24, width=48, height=36, points=1500,
                                 supersample=1)
    other_ext = extend_synthetic_scene(other, tmp_path / "other_ext", fraction=0.5)
    with pytest.raises(ExtensionError, match="of the old run stands"):
        ExtensionPipeline(config(other_ext, extension["system"], tmp_path / "b"), extension["base_run"]).run()
    reused = tmp_path / "reused.yaml"
    header = tiny_system.read_text().split("edges:")[0]  # the old edges left out (they may be)
    reused.write_text(header + "edges:" + NEW_EDGES.replace("ed-d0", "ea-d0"))
    with pytest.raises(ExtensionError, match=r"name devices of the old plan \(ea-d0\)"):
        ExtensionPipeline(config(extension["scene"], reused, tmp_path / "c"), extension["base_run"]).run()
    assert not any((tmp_path / n).exists() for n in "abc")


@pytest.mark.slow
def test_the_extend_command_reaches_the_extension_and_its_errors(extension: dict, tiny_system: Path,
                                                                 tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``radiant extend`` builds its configuration from its own options (it once read run's
    --edge-epochs, which it did not define, and crashed on every call) and reports the pipeline's
    errors as a command's: a system that adds no edge exits 2 with the reason, writing nothing."""
    from radiant.cli import build_parser, main
    from radiant.cli.run import run_config_from_args

    base = ["extend", "--run", str(extension["base_run"]), "--scene", str(extension["scene"])]
    args = build_parser(["extend"]).parse_args(
        [*base, "--system", str(extension["system"]), "--out", str(tmp_path / "x"), "--edge-epochs", "2",
         "--cloud-epochs", "3", "--profile", "assumed"])
    cfg = run_config_from_args(args, tmp_path / "x")
    assert (cfg.edge_epochs, cfg.cloud_epochs, cfg.executor, cfg.profile) == (2, 3, "local", "assumed")
    code = main([*base, "--system", str(tiny_system), "--out", str(tmp_path / "y"), "--profile", "assumed",
                 "--no-lpips"])
    assert code == 2 and "adds no edge" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
    # somebody else's folder is not written into
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("mine\n")
    code = main([*base, "--system", str(extension["system"]), "--out", str(foreign), "--profile", "assumed"])
    assert code == 2 and "holds other files (todo.txt) and no run" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["todo.txt"]
    inside = extension["base_run"] / "grown"  # the base run's folder holds its own work only
    code = main([*base, "--system", str(extension["system"]), "--out", str(inside), "--profile", "assumed"])
    assert code == 2 and "is inside the base run" in capsys.readouterr().err and not inside.exists()


@pytest.mark.slow
def test_a_damaged_base_model_is_refused_before_the_new_devices_train(extension: dict, tmp_path: Path) -> None:
    import shutil

    from radiant.gaussians.ply import PlyFormatError
    from radiant.runtime.extend import ExtensionPipeline

    damaged = tmp_path / "damaged"
    shutil.copytree(extension["base_run"], damaged)
    ply = damaged / "global.ply"
    ply.write_bytes(ply.read_bytes()[: ply.stat().st_size // 2])
    with pytest.raises(PlyFormatError, match="global.ply"):
        ExtensionPipeline(config(extension["scene"], extension["system"], tmp_path / "new"), damaged)
    assert not (tmp_path / "new").exists()


@pytest.mark.slow
def test_an_extension_says_when_its_devices_train_otherwise_than_the_base_run(extension: dict,
                                                                               tmp_path: Path) -> None:
    """The new area is trained as asked, but a device setting unlike the base run's (a changed
    default, say) is named in the log before any work."""
    from dataclasses import replace

    from radiant.runtime.extend import ExtensionPipeline

    same = config(extension["scene"], extension["system"], tmp_path / "new")
    assert same.step_rule == "fixed"  # the base run's: its steps per image are not read
    notes = []
    for cfg in (same, replace(same, steps_per_image=same.steps_per_image + 1), replace(same, steps_scaler=2.0)):
        logged: list[str] = []
        ExtensionPipeline(cfg, extension["base_run"], log=logged.append).prepare()
        notes.append([m for m in logged if "train otherwise than the base run" in m])
    assert notes[0] == notes[1] == [] and len(notes[2]) == 1
    assert "steps_scaler 1.0 -> 2.0" in notes[2][0] and "latency.json" in notes[2][0]


@pytest.mark.slow
def test_the_seam_retrains_the_whole_concatenation_on_all_its_views(extension: dict) -> None:
    """Not only those over the overlap: the new area's inner views keep the new Gaussians the seam
    views see where the new interior needs them; and ownership drops neither side before retraining
    (docs/hierarchy.md, sessions 20 and 21)."""
    fusion = json.loads((extension["run"] / "latency.json").read_text())["cloud"]["seam"]["fusion"]
    assert fusion["views"] == fusion["views_total"] > 0
    assert fusion["dropped_by_ownership"] == 0 and fusion["gaussians_in"] > 0


def test_the_old_runs_test_views_must_be_the_extension_scenes(extension: dict, tmp_path: Path) -> None:
    """The old area is scored on the old run's test views: one the scene lacks, one it now trains
    on, or one whose image changed would report the old model against other views, silently (found
    by an audit: "old area 18.26 -> 18.24 dB" for a run that had measured 21.49)."""
    import shutil

    from PIL import Image

    from radiant.runtime.extend import ExtensionPipeline
    from radiant.runtime.extend_plan import ExtensionError

    base_run = extension["base_run"]
    names = sorted(v["name"] for v in json.loads((base_run / "metrics.json").read_text())["views"])
    changed = shutil.copytree(extension["scene"], tmp_path / "changed")
    img = np.asarray(Image.open(changed / "images" / names[0]))
    Image.fromarray(255 - img).save(changed / "images" / names[0])
    with pytest.raises(ExtensionError, match=rf"image {names[0]} \(a test view of the old run\) differs"):
        ExtensionPipeline(config(changed, extension["system"], tmp_path / "a"), base_run).run()
    resplit = shutil.copytree(extension["scene"], tmp_path / "resplit")
    split = json.loads((resplit / "split.json").read_text())
    split["test"] = [n for n in split["test"] if n != names[0]]
    (resplit / "split.json").write_text(json.dumps(split))
    with pytest.raises(ExtensionError, match=rf"1 test view of the old run \({names[0]}\) is a training view here"):
        ExtensionPipeline(config(resplit, extension["system"], tmp_path / "b"), base_run).run()
    other_run = shutil.copytree(base_run, tmp_path / "other_run")
    metrics = json.loads((other_run / "metrics.json").read_text())
    metrics["views"].append({**metrics["views"][0], "name": "img_99999.png"})
    (other_run / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(ExtensionError, match=r"lacks 1 test view of the old run \(img_99999\.png"):
        ExtensionPipeline(config(extension["scene"], extension["system"], tmp_path / "c"), other_run).run()
    assert not any((tmp_path / n).exists() for n in "abc")
