"""Training with the gsplat backend on a CUDA device (radiant.train.config.training_device): the
parameters, images and optimiser state live on the GPU, the model comes back to the CPU, a
checkpoint resumes there; without a CUDA device the backend is refused before any work.

The CUDA tests are skipped on a machine without a GPU (CI); `python -m radiant.bench gpu` runs them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from radiant.train import TrainConfig, evaluate, scene_extent_of, train_gaussians
from radiant.train.config import training_device
from radiant.train.evaluate import iter_renders

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")

BASE = dict(sh_degree=1, seed=0)


def test_only_the_gsplat_backend_trains_on_the_gpu() -> None:
    for backend in ("auto", "native", "torch"):
        assert training_device(TrainConfig(backend=backend)) == torch.device("cpu")


@no_cuda
def test_gsplat_without_cuda_is_refused_before_any_work(tiny_scene) -> None:
    from radiant.train import train_from_images

    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=5, backend="gsplat", **BASE)
    with pytest.raises(ValueError, match="backend gsplat trains on a CUDA device"):
        training_device(cfg)

    def initializer(*_a, **_k):  # type: ignore[no-untyped-def]
        raise AssertionError("the initialisation ran before the backend was checked")

    with pytest.raises(ValueError, match="backend gsplat trains on a CUDA device"):
        train_from_images([v.camera for v in views], [v.image.numpy() for v in views], cfg,
                          initializer=initializer)
    with pytest.raises(ValueError, match="backend gsplat renders on a CUDA device"):
        next(iter_renders(model, [views[0].camera], backend="gsplat"))


@pytest.mark.cuda
@needs_cuda
def test_gsplat_training_learns_and_returns_a_cpu_model(tiny_scene, tmp_path: Path) -> None:
    model, views, _ = tiny_scene
    cams = [v.camera for v in views]
    extent = scene_extent_of(cams)
    cfg = TrainConfig(iters=300, densify_start=50, densify_every=50, densify_stop=250, opacity_reset_every=10_000,
                      backend="gsplat", **BASE)
    before = evaluate(model, cams, [v.image for v in views], backend="gsplat", with_lpips=False)["psnr"]
    res = train_gaussians(model, views, cfg, scene_extent=extent)
    assert res.model.means.device.type == "cpu" and len(res.model) > 0
    after_gpu = evaluate(res.model, cams, [v.image for v in views], backend="gsplat", with_lpips=False)["psnr"]
    after_cpu = evaluate(res.model, cams, [v.image for v in views], backend="native", with_lpips=False)["psnr"]
    assert after_gpu > before + 3.0, (before, after_gpu)
    assert after_cpu == pytest.approx(after_gpu, abs=0.1)  # the two rasterizers agree on the trained model
    assert res.stats["densification_totals"]["clone"] + res.stats["densification_totals"]["split"] > 0


@pytest.mark.cuda
@needs_cuda
def test_gsplat_training_checkpoints_and_resumes_on_the_gpu(tiny_scene, tmp_path: Path) -> None:
    model, views, _ = tiny_scene
    extent = scene_extent_of([v.camera for v in views])
    cfg = TrainConfig(iters=120, densify_start=20, densify_every=20, densify_stop=100, opacity_reset_every=10_000,
                      backend="gsplat", checkpoint_every=60, checkpoint_dir=str(tmp_path), **BASE)

    class Stop(Exception):
        pass

    def stop_at_60(rec: dict) -> None:
        if rec["step"] == 59:
            raise Stop

    with pytest.raises(Stop):
        train_gaussians(model, views, cfg, scene_extent=extent, progress=stop_at_60)
    resumed = train_gaussians(model, views, cfg, scene_extent=extent, resume=tmp_path)
    assert resumed.steps == 120 and resumed.stats["resumed_from_step"] == 60
    assert resumed.model.means.device.type == "cpu" and len(resumed.model) > 0
    assert torch.isfinite(resumed.model.means).all()
    # a GPU step is not bit-reproducible (atomics in gsplat's backward): the resumed run is close to,
    # not equal to, an uninterrupted one
    full = train_gaussians(model, views, replace(cfg, checkpoint_dir=None), scene_extent=extent)
    assert abs(resumed.history[-1]["psnr"] - full.history[-1]["psnr"]) < 3.0
