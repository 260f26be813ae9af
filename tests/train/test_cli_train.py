"""``radiant train`` / ``eval`` / ``render`` on a tiny COLMAP scene, in process (fast)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from train_scenes import render_images, tiny_cameras, true_model

from radiant.cli import main
from radiant.data.colmap import write_colmap_model
from radiant.gaussians.ply import load_ply
from radiant.metrics import psnr, ssim

N_VIEWS = 10  # names img_000..img_009; the default split makes img_000 and img_008 test views


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tiny_scene")
    truth = true_model()
    cams = tiny_cameras(N_VIEWS, width=40, height=30)
    (root / "images").mkdir()
    for cam, img in zip(cams, render_images(truth, cams), strict=True):
        Image.fromarray((img.numpy() * 255).round().astype(np.uint8)).save(root / "images" / cam.name)
    pts = truth.means.numpy()[::3] + np.random.default_rng(0).normal(0, 0.03, (100, 3))
    cols = np.full((len(pts), 3), 128, np.uint8)
    write_colmap_model(root / "sparse" / "0", cams, pts, cols)
    return root


COMMON = ["--iters", "40", "--threads", "1", "--sh-degree", "1", "--no-progress", "--densify-start", "10",
          "--densify-every", "10", "--densify-stop", "30"]


def test_train_eval_render_agree(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "model.ply"
    assert main(["train", "--scene", str(scene_dir), "--out", str(out), *COMMON]) == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    assert set(summary["phases"]) == {"load", "init", "train", "save"}
    assert summary["steps"] == 40 and summary["images"] == N_VIEWS - 2
    assert summary["final_gaussians"] == len(load_ply(out))
    assert summary["model_bytes"] == out.stat().st_size
    assert summary["init"]["method"] == "sparse" and summary["initial_gaussians"] == 100
    assert summary["config"]["iters"] == 40

    metrics_path = tmp_path / "metrics.json"
    assert main(["eval", "--scene", str(scene_dir), "--model", str(out), "--out", str(metrics_path),
                 "--no-lpips", "--threads", "1"]) == 0
    metrics = json.loads(metrics_path.read_text())
    assert [v["name"] for v in metrics["views"]] == ["img_000.png", "img_008.png"]
    assert metrics["lpips"] is None and metrics["lpips_reason"]
    assert metrics["psnr"] == pytest.approx(np.mean([v["psnr"] for v in metrics["views"]]))

    render_dir = tmp_path / "renders"
    assert main(["render", "--scene", str(scene_dir), "--model", str(out), "--out", str(render_dir),
                 "--threads", "1"]) == 0
    listing = json.loads((render_dir / "render.json").read_text())
    assert [v["file"] for v in listing["views"]] == ["img_000.png", "img_008.png"]
    # a render of another split into the same folder replaces the earlier one's PNGs, keeps others
    (render_dir / "notes.png").write_bytes(b"mine")
    assert main(["render", "--scene", str(scene_dir), "--model", str(out), "--out", str(render_dir),
                 "--threads", "1", "--split", "all"]) == 0
    assert main(["render", "--scene", str(scene_dir), "--model", str(out), "--out", str(render_dir),
                 "--threads", "1"]) == 0
    assert sorted(p.name for p in render_dir.iterdir()) == ["img_000.png", "img_008.png", "notes.png", "render.json"]
    # Metrics of the written PNGs are exactly what eval reported (same 8-bit pixels).
    for view in metrics["views"]:
        png = torch.from_numpy(np.asarray(Image.open(render_dir / view["name"])).astype(np.float32) / 255)
        gt = torch.from_numpy(np.asarray(Image.open(scene_dir / "images" / view["name"])).astype(np.float32) / 255)
        assert float(psnr(png, gt)) == view["psnr"]
        assert float(ssim(png, gt)) == view["ssim"]


def test_train_with_image_list_random_init_and_resume(scene_dir: Path, tmp_path: Path) -> None:
    names = tmp_path / "names.txt"
    names.write_text("# device images\nimg_001.png\nimg_002.png\nimg_003.png\n\nimg_004.png\n")
    out = tmp_path / "dev.ply"
    args = ["train", "--scene", str(scene_dir), "--out", str(out), "--images", str(names), "--init", "random",
            "--random-points", "200", "--checkpoint-every", "20", *COMMON]
    assert main(args) == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["images"] == 4 and summary["init"]["method"] == "random"
    ckpt = out.with_suffix(".ckpt") / "checkpoint.npz"
    assert ckpt.is_file()
    # Resuming a finished run reproduces the same model; the options come from the checkpoint.
    out2 = tmp_path / "dev2.ply"
    assert main(["train", "--scene", str(scene_dir), "--out", str(out2), "--images", str(names),
                 "--resume", str(ckpt), "--no-progress", "--threads", "1"]) == 0
    a, b = load_ply(out), load_ply(out2)
    assert torch.equal(a.means, b.means)
    # A conflicting option is refused.
    assert main(["train", "--scene", str(scene_dir), "--out", str(out2), "--images", str(names),
                 "--resume", str(ckpt), "--no-progress", "--ssim-lambda", "0.5"]) == 2


def test_checkpoints_are_never_written_over_another_runs(scene_dir: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """The same command again without --resume replaced a checkpoint at step 2,000 with its own at
    600; a resumed copy wrote over the run it was copied from; an option that could not apply was
    silently dropped (an audit, session 26)."""
    import argparse
    import shutil

    from radiant.cli.train import interrupted_train_hint

    out = tmp_path / "m.ply"
    args = ["train", "--scene", str(scene_dir), "--out", str(out), "--checkpoint-every", "20", *COMMON]
    assert main(args) == 0
    ckpt = out.with_suffix(".ckpt") / "checkpoint.npz"
    before = ckpt.read_bytes()
    capsys.readouterr()
    assert main(args) == 2  # the same command again
    err = capsys.readouterr().err
    assert "a checkpoint of an earlier run is there (step 40)" in err and f"--resume {ckpt} continues it" in err
    assert ckpt.read_bytes() == before
    # a copy resumed is a branch: its checkpoints go beside its own --out, the original stays
    branch = shutil.copy(ckpt, tmp_path / "branch.npz")
    assert main(["train", "--scene", str(scene_dir), "--out", str(tmp_path / "b.ply"), "--resume", str(branch),
                 "--no-progress", "--background", "black"]) == 0  # black is the scene's 0,0,0
    text = capsys.readouterr().out
    assert f"resuming {branch} at step 40 of 40; checkpoints to {tmp_path / 'b.ckpt'}" in text
    assert "0 steps in" in text and "resumed at step 40" in text
    assert (tmp_path / "b.ckpt" / "checkpoint.npz").is_file() and ckpt.read_bytes() == before
    hint = interrupted_train_hint(argparse.Namespace(checkpoint_dir=None, resume=branch, out=tmp_path / "b.ply"))
    assert hint == f"; --resume {tmp_path / 'b.ckpt' / 'checkpoint.npz'} continues from its step 40 (the same options, or none)"
    assert "no checkpoint was written" in interrupted_train_hint(
        argparse.Namespace(checkpoint_dir=None, resume=None, out=tmp_path / "none.ply"))
    for extra, message in ((["--resume", str(ckpt), "--init", "random"], "--init: a resumed run's model comes from"),
                           (["--random-points", "50"], "--random-points: the points of --init random"),
                           (["--sfm-max-size", "100"], "--sfm-max-size: the image size of --init sfm's"),
                           (["--prune-opa", "0.6", *COMMON], "prune_opa must be in [0, 0.5)")):
        assert main(["train", "--scene", str(scene_dir), "--out", str(tmp_path / "x.ply"), "--no-progress",
                     *extra]) == 2, extra
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x.ply").exists()


def test_a_training_that_pruned_every_gaussian_writes_no_model(scene_dir: Path, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    import dataclasses

    import radiant.train
    from radiant.gaussians import GaussianModel

    real = radiant.train.train_from_images
    monkeypatch.setattr(radiant.train, "train_from_images",  # what --prune-opa 0.9 did before it was refused
                        lambda *a, **k: dataclasses.replace(real(*a, **k), model=GaussianModel.empty(1)))
    out = tmp_path / "m.ply"
    assert main(["train", "--scene", str(scene_dir), "--out", str(out), *COMMON]) == 2
    assert "training ended with no Gaussians" in capsys.readouterr().err and not out.exists()


def test_a_model_of_another_scene_is_noted(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.gaussians import GaussianModel
    from radiant.gaussians.ply import save_ply

    out = tmp_path / "m.ply"
    assert main(["train", "--scene", str(scene_dir), "--out", str(out), *COMMON]) == 0
    assert main(["eval", "--scene", str(scene_dir), "--model", str(out), "--out", str(tmp_path / "e.json"),
                 "--no-lpips"]) == 0
    assert "note:" not in capsys.readouterr().err  # its own scene's cameras see its Gaussians
    model = load_ply(out)
    elsewhere = tmp_path / "elsewhere.ply"  # the same model 1,000 units away: in view of no camera
    save_ply(GaussianModel(**{**model.tensors(), "means": model.means + 1000.0}), elsewhere)
    for command, target in (("eval", tmp_path / "e2.json"), ("render", tmp_path / "r")):
        assert main([command, "--scene", str(scene_dir), "--model", str(elsewhere), "--out", str(target),
                     "--threads", "1"]) == 0
        err = capsys.readouterr().err
        assert "note: 0% of" in err and "is it this scene's model?" in err, command


def test_cli_bad_inputs(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "m.ply")
    assert main(["train", "--scene", str(scene_dir), "--out", out, "--images", "img_001.png,nope.png", *COMMON]) == 2
    assert "nope.png" in capsys.readouterr().err
    assert main(["train", "--scene", str(tmp_path / "missing"), "--out", out, *COMMON]) == 2
    assert "does not exist" in capsys.readouterr().err
    corrupt = tmp_path / "c.pt"
    corrupt.write_bytes(b"not a checkpoint")
    assert main(["train", "--scene", str(scene_dir), "--out", out, "--resume", str(corrupt), *COMMON]) == 2
    assert "checkpoint" in capsys.readouterr().err

    # A scene whose image file is missing.
    broken = tmp_path / "broken"
    (broken / "images").mkdir(parents=True)
    for p in (scene_dir / "images").iterdir():
        if p.name != "img_003.png":
            (broken / "images" / p.name).write_bytes(p.read_bytes())
    (broken / "sparse").symlink_to(scene_dir / "sparse", target_is_directory=True)
    assert main(["train", "--scene", str(broken), "--out", out, *COMMON]) == 2
    assert "img_003.png" in capsys.readouterr().err

    # A scene with no cameras.
    empty = tmp_path / "empty"
    (empty / "images").mkdir(parents=True)
    (empty / "sparse" / "0").mkdir(parents=True)
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (empty / "sparse" / "0" / name).write_text("# empty\n")
    assert main(["train", "--scene", str(empty), "--out", out, *COMMON]) == 2
    assert "no cameras" in capsys.readouterr().err


def test_eval_and_render_refuse_bad_options_and_empty_models(scene_dir: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.gaussians import GaussianModel
    from radiant.gaussians.ply import save_ply

    model = tmp_path / "m.ply"
    save_ply(GaussianModel.empty(1), tmp_path / "empty.ply")
    assert main(["train", "--scene", str(scene_dir), "--out", str(model), *COMMON]) == 0
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for command, out, option, message in (
            ("eval", tmp_path / "e.json", ["--threads", "0"], "--threads must be positive, got 0"),
            ("render", tmp_path / "r", ["--threads", "-1"], "--threads must be positive, got -1"),
            ("eval", tmp_path / "e.json", ["--threads", "100000"], "--threads must be at most 1024"),
            ("eval", tmp_path, [], f"--out {tmp_path}: is a folder; give the file to write"),
            ("eval", a_file / "e.json", [], f"{a_file} is a file, not a folder"),
            ("render", a_file, [], f"--out {a_file}: is a file; give the folder to write"),
            ("render", scene_dir / "images", [], "is the scene's image folder"),
            ("render", scene_dir / "images" / "sub", [], "is the scene's image folder"),
            ("render", scene_dir, [], "is the scene folder itself"),
            ("render", scene_dir / "sparse" / "0", [], "is the scene's COLMAP model folder")):
        assert main([command, "--scene", str(scene_dir), "--model", str(model), "--out", str(out), *option]) == 2
        assert message in capsys.readouterr().err
    for command, out in (("eval", tmp_path / "e.json"), ("render", tmp_path / "r")):
        assert main([command, "--scene", str(scene_dir), "--model", str(tmp_path / "empty.ply"), "--out", str(out)]) == 2
        assert "the model has no Gaussians" in capsys.readouterr().err
    assert not (tmp_path / "e.json").exists() and not (tmp_path / "r").exists()
    assert not (scene_dir / "images" / "render.json").exists() and not (scene_dir / "images" / "sub").exists()
    assert not (scene_dir / "render.json").exists() and not (scene_dir / "sparse" / "0" / "render.json").exists()


def test_train_benchmark_runs_and_reports(scene_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``python -m radiant.bench train`` (its own subprocess per run) on the tiny scene: the JSON record."""
    from radiant.bench.train import main as bench_main

    assert bench_main(["--scene", str(scene_dir), "--steps-scaler", "0.002", "--threads", "1", "--set", "sh_degree=1",
                       "--set", "absgrad=true", "--progress-every", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (run,) = out["runs"]
    assert run["steps"] == 40 and run["train_views"] == N_VIEWS - 2 and run["test_views"] == 2
    assert run["overrides"] == {"sh_degree": 1, "absgrad": True}
    assert np.isfinite(run["test_psnr"]) and 0 < run["test_ssim"] <= 1
    assert run["final_gaussians"] > 0 and run["train_seconds"] > 0 and run["peak_rss_mib"] > 0
