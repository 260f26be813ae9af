"""The device job (radiant.train.train_from_images) and the trainer's state object (TrainState)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from radiant.gaussians import GaussianModel
from radiant.sfm import InitResult
from radiant.train import (
    CheckpointError,
    TrainConfig,
    TrainState,
    TrainView,
    scene_extent_of,
    train_from_images,
    train_gaussians,
)
from radiant.train.checkpoint import (
    capture_global_rng,
    load_checkpoint,
    save_checkpoint,
    seeded_global_rng,
    views_digest,
)

BASE = dict(sh_degree=1, num_threads=1, backend="native")


def _cams_images(views: list[TrainView]) -> tuple[list, list[np.ndarray]]:
    return [v.camera for v in views], [v.image.numpy() for v in views]


def _points(model: GaussianModel) -> tuple[np.ndarray, np.ndarray]:
    rgb = (model.sh0[:, 0] * 0.28209479177387814 + 0.5).clamp(0, 1)
    return model.means.numpy().copy(), (rgb.numpy() * 255).round().astype(np.uint8)


def test_sparse_job_is_the_hand_written_pipeline_bit_for_bit(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cams, images = _cams_images(views)
    pts, cols = _points(model)
    cfg = TrainConfig(iters=30, densify_start=5, densify_every=5, densify_stop=25, **BASE)
    job = train_from_images(cams, images, cfg, init="sparse", points=pts, colors=cols)
    by_hand = train_gaussians(GaussianModel.from_points(pts, cols, sh_degree=1), views, cfg,
                              scene_extent=scene_extent_of(cams))
    for name, a in by_hand.model.tensors().items():
        assert torch.equal(a, getattr(job.model, name)), name
    assert job.init_method == "sparse" and job.n_points == len(pts) and job.steps == 30
    assert job.message == "" and job.init_message == "" and job.result is not None
    assert job.train_s == job.result.seconds > 0 and [h["loss"] for h in job.history] == [
        h["loss"] for h in by_hand.history]
    assert job.scene_extent == scene_extent_of(cams)


def test_sfm_job_calls_the_initializer_with_the_options_as_given(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cams, images = _cams_images(views)
    pts, cols = _points(model)
    calls: list[tuple[int, int, dict]] = []

    def initializer(cameras, imgs, **options) -> InitResult:
        calls.append((len(cameras), len(imgs), options))
        return InitResult(pts.astype(np.float32), cols, 0.0, "fallback", "sampled for the test")

    cfg = TrainConfig(iters=5, densify=False, **BASE)
    job = train_from_images(cams, images, cfg, sfm_options={"seed": 7, "matcher": "spatial"}, initializer=initializer)
    assert calls == [(len(cams), len(cams), {"seed": 7, "matcher": "spatial"})]
    assert job.init_method == "fallback" and job.init_message == "sampled for the test"
    assert job.init_result is not None and job.n_points == len(pts) and len(job.model) == len(pts)
    assert job.init_s >= 0 and job.steps == 5


def test_empty_initialisation_or_no_cameras_give_an_empty_model_and_a_reason(tiny_scene) -> None:
    _model, views, _ = tiny_scene
    cams, images = _cams_images(views)

    def nothing(cameras, imgs, **options) -> InitResult:
        return InitResult(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), 0.0, "sfm", "no pairs matched")

    cfg = TrainConfig(iters=5, **BASE)
    job = train_from_images(cams, images, cfg, initializer=nothing)
    assert len(job.model) == 0 and job.model.sh_degree == 1 and job.result is None and job.steps == 0
    assert "no points" in job.message and "no pairs matched" in job.message and job.history == []
    job = train_from_images([], [], cfg, initializer=nothing)
    assert len(job.model) == 0 and job.message == "empty model: no cameras"


def test_random_job_is_seeded_and_depths_come_from_the_reference_points(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cams, images = _cams_images(views)
    cfg = TrainConfig(iters=3, densify=False, spatial_order=False, **BASE)  # (points in the order drawn)
    a = train_from_images(cams, images, cfg, init="random", random_points=50, points=model.means.numpy())
    b = train_from_images(cams, images, cfg, init="random", random_points=50, points=model.means.numpy())
    c = train_from_images(cams, images, replace(cfg, seed=1), init="random", random_points=50,
                          points=model.means.numpy())
    assert a.init_method == "random" and a.n_points == 50 and "triangulated points" in a.init_message
    assert torch.equal(a.model.means, b.model.means) and not torch.equal(a.model.means, c.model.means)
    no_ref = train_from_images(cams, images, cfg, init="random", random_points=50)
    assert "triangulated points" not in no_ref.init_message

    # where the points lie (3 steps barely move them): each at a depth of the range its cue gives, in
    # the camera whose frustum drew it (sample_frusta: the first 50 // n to the first camera, ...)
    from radiant.sfm.fallback import estimate_depth_range

    def depths_in_their_cameras(means: torch.Tensor) -> np.ndarray:
        per = [len(means) // len(cams) + (i < len(means) % len(cams)) for i in range(len(cams))]
        owner = np.repeat(np.arange(len(cams)), per)
        pts = means.detach().numpy().astype(np.float64)
        return np.array([(cams[o].R @ x + cams[o].t)[2] for o, x in zip(owner, pts, strict=True)])

    (near, far), _ = estimate_depth_range(cams, model.means.numpy())
    (near0, far0), _ = estimate_depth_range(cams)
    # the cue-less range is wider (1.6-4.9 against 2.7-4.1 here): 50 points drawn in it would not all
    # fall in the reference points' range
    assert near0 < near and far0 > far, ((near, far), (near0, far0))
    for job, (lo, hi) in ((a, (near, far)), (no_ref, (near0, far0))):
        z = depths_in_their_cameras(job.model.means)
        slack = 0.02 * (hi - lo)
        assert np.all(z >= lo - slack) and np.all(z <= hi + slack), (lo, hi, z.min(), z.max())


def test_uint8_images_are_scaled_to_unit_range(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cams, images = _cams_images(views)
    as_u8 = [(im * 255).round().astype(np.uint8) for im in images]
    pts, cols = _points(model)
    cfg = TrainConfig(iters=2, densify=False, **BASE)
    job = train_from_images(cams, as_u8, cfg, init="sparse", points=pts, colors=cols)
    quantised = [TrainView(c, torch.from_numpy(im.astype(np.float32) / np.float32(255))) for c, im in
                 zip(cams, as_u8, strict=True)]
    by_hand = train_gaussians(GaussianModel.from_points(pts, cols, sh_degree=1), quantised, cfg,
                              scene_extent=scene_extent_of(cams))
    assert torch.equal(job.model.means, by_hand.model.means)


def test_job_bad_inputs_are_value_errors(tiny_scene) -> None:
    _model, views, _ = tiny_scene
    cams, images = _cams_images(views)
    cfg = TrainConfig(iters=2, **BASE)
    with pytest.raises(ValueError, match="cameras but"):
        train_from_images(cams, images[:-1], cfg)
    with pytest.raises(ValueError, match="needs the initial points"):
        train_from_images(cams, images, cfg, init="sparse")
    with pytest.raises(ValueError, match="unknown initialisation"):
        train_from_images(cams, images, cfg, init="colmap")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="positive number of points"):
        train_from_images(cams, images, cfg, init="random", random_points=0)


def test_state_round_trips_through_a_checkpoint(tiny_scene, tmp_path: Path) -> None:
    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=20, densify_start=4, densify_every=4, densify_stop=16, background="random",
                      checkpoint_every=10, checkpoint_dir=str(tmp_path), **BASE)
    fresh = TrainState.fresh(model, views, cfg, scene_extent=2.0)
    assert fresh.step == 0 and fresh.order == [] and fresh.history == [] and fresh.events == []
    assert fresh.fingerprint["views"] == views_digest(views) and fresh.fingerprint["extent"] == 2.0
    # Not yet installed: the checkpoint holds the seeded global RNGs, and the process's are untouched.
    before = capture_global_rng()
    fresh.to_checkpoint(tmp_path / "fresh.pt")
    assert torch.equal(capture_global_rng()["torch"], before["torch"])
    saved = load_checkpoint(tmp_path / "fresh.pt")["rng"]
    assert torch.equal(saved["torch"], seeded_global_rng(cfg.seed)["torch"])

    class Stop(Exception):
        pass

    def stop_at_10(rec: dict) -> None:
        if rec["step"] == 9:
            raise Stop

    with pytest.raises(Stop):
        train_gaussians(model, views, cfg, scene_extent=2.0, progress=stop_at_10)
    state = TrainState.from_checkpoint(tmp_path)
    assert state.step == 10 and len(state.history) == 10
    assert len(state.order) == len(views) and state.order_pos == 10 % len(views)  # one permutation per epoch
    assert state.config == cfg and state.scene_extent == 2.0
    assert torch.equal(state.initial_model.means, model.means)
    # Writing the loaded state again gives a checkpoint that loads to the same state.
    state.to_checkpoint(tmp_path / "again.pt")
    again = TrainState.from_checkpoint(tmp_path / "again.pt")
    for name in state.params:
        assert torch.equal(state.params[name], again.params[name]), name
    assert again.order == state.order and again.order_pos == state.order_pos and again.step == state.step
    assert again.order_rng.bit_generator.state == state.order_rng.bit_generator.state
    assert torch.equal(again.background_rng.get_state(), state.background_rng.get_state())
    assert torch.equal(again.global_rng["torch"], state.global_rng["torch"])
    assert again.optimizers["means"].state_dict()["state"][0]["step"] == 10


def test_checkpoint_with_an_unusable_configuration_is_a_checkpoint_error(tiny_scene, tmp_path: Path) -> None:
    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=2, densify=False, **BASE)
    state = TrainState.fresh(model, views, cfg, scene_extent=1.0)
    state.to_checkpoint(tmp_path / "ok.npz")
    data = load_checkpoint(tmp_path / "ok.npz")
    data["config"] = data["config"].replace('"iters": 2', '"iters": 2, "no_such_field": 1')
    save_checkpoint(tmp_path / "bad.npz", {k: v for k, v in data.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match="bad.npz: checkpoint holds an unusable configuration"):
        TrainState.from_checkpoint(tmp_path / "bad.npz")
