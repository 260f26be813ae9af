"""The trainer: learning, densification schedule, opacity reset, checkpoints and exact resume, bad inputs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from radiant.gaussians import GaussianModel
from radiant.train import (
    CheckpointError,
    TrainConfig,
    TrainView,
    evaluate,
    field_docs,
    load_checkpoint,
    scene_extent_of,
    train_gaussians,
)

# One thread: bit-exact repeatability (and no oversubscription on a shared 2-core CI box).
BASE = dict(sh_degree=1, num_threads=1, backend="native")


def _extent(views: list[TrainView]) -> float:
    return scene_extent_of([v.camera for v in views])


def test_config_schedule_scales_every_step_count() -> None:
    s = TrainConfig(steps_scaler=0.35).schedule()
    assert (s.total, s.densify_start, s.densify_every, s.densify_stop, s.opacity_reset_every, s.sh_increase_every) == (
        7000, 175, 35, 5250, 1050, 350)
    full = TrainConfig().schedule()
    assert (full.total, full.densify_start, full.densify_every, full.densify_stop, full.opacity_reset_every) == (
        20000, 500, 100, 15000, 3000)
    assert TrainConfig().shN_lr_value == pytest.approx(2.5e-3 / 20)


def test_config_docs_cover_every_field_and_bad_values_are_errors() -> None:
    docs = field_docs()
    from dataclasses import fields

    assert {f.name for f in fields(TrainConfig)} == set(docs)
    assert all(docs.values())
    with pytest.raises(ValueError, match="background"):
        TrainConfig(background="purple")
    with pytest.raises(ValueError, match="steps_scaler"):
        TrainConfig(steps_scaler=0)
    assert TrainConfig(background="0.5,0.25,1").background == (0.5, 0.25, 1.0)
    from radiant.train.config import background_rgb

    assert background_rgb("White") == (1.0, 1.0, 1.0) and background_rgb([0, 0, 0]) == background_rgb("black")
    assert background_rgb("random") is None and background_rgb("0.5,0.25,1") == (0.5, 0.25, 1.0)
    with pytest.raises(ValueError, match="densify must be true or false"):
        TrainConfig(densify="False")  # type: ignore[arg-type]  # a truthy string is not a flag
    with pytest.raises(ValueError, match=r"seed must be >= 0, got -1"):  # (numpy's own: "expected non-negative")
        TrainConfig(seed=-1)
    with pytest.raises(ValueError, match=r"prune_opa must be in \[0, 0.5\)"):  # resets at 2 x: every Gaussian pruned
        TrainConfig(prune_opa=0.5)
    with pytest.raises(ValueError, match=r"prune_opa must be above 0 when densifying"):  # a reset to a logit of -inf
        TrainConfig(prune_opa=0.0)
    assert TrainConfig(prune_opa=0.0, densify=False).prune_opa == 0.0  # no densification, no reset
    # a scaled period is at least one step (0 would mean the full SH degree from the first step)
    assert TrainConfig(sh_increase_every=1, steps_scaler=0.35).schedule().sh_increase_every == 1
    assert TrainConfig(sh_increase_every=0).schedule().sh_increase_every == 0


def test_loss_decreases_and_psnr_rises(tiny_scene) -> None:
    model, views, _truth = tiny_scene
    cfg = TrainConfig(iters=150, densify=False, sh_increase_every=50, **BASE)
    before = evaluate(model, [v.camera for v in views], [v.image for v in views], with_lpips=False)
    res = train_gaussians(model, views, cfg, scene_extent=_extent(views))
    after = evaluate(res.model, [v.camera for v in views], [v.image for v in views], with_lpips=False)
    first = sum(h["loss"] for h in res.history[:12]) / 12
    last = sum(h["loss"] for h in res.history[-12:]) / 12
    assert last < 0.6 * first
    assert after["psnr"] > before["psnr"] + 5.0
    assert after["ssim"] > before["ssim"]
    assert len(res.model) == len(model)  # densify=False: no Gaussian added or removed
    assert res.steps == 150 and len(res.history) == 150
    assert [h["sh_degree"] for h in res.history[::50]] == [0, 1, 1]


def _densify_setup(tiny_scene) -> tuple[GaussianModel, list[TrainView], TrainConfig]:
    model, views, _ = tiny_scene
    # Five nearly transparent Gaussians far outside every view: no gradient ever reaches them,
    # so the first refinement must prune them.
    far = GaussianModel.from_points(torch.tensor([[40.0, 40.0, 0.0]]).repeat(5, 1) + torch.arange(5.0)[:, None],
                                    torch.full((5, 3), 0.5), sh_degree=1, init_opacity=0.001)
    # Half the Gaussians small (cloned when their gradient is high), half large (split).
    half = torch.arange(len(model)) % 2 == 0
    scales = torch.where(half[:, None], model.scales - math.log(8.0), model.scales)
    model = GaussianModel(model.means, scales, model.quats, model.opacities, model.sh0, model.shN)
    start = GaussianModel.concatenate([model, far])
    cfg = TrainConfig(iters=120, densify_start=20, densify_every=20, densify_stop=100, opacity_reset_every=50,
                      grow_grad2d=0.002, grow_scale3d=0.05, sh_increase_every=40, **BASE)
    return start, views, cfg


def test_densification_clones_splits_prunes_and_resets_on_schedule(tiny_scene, tmp_path: Path) -> None:
    start, views, cfg = _densify_setup(tiny_scene)
    # A checkpoint right after step 50 (51 steps done) shows the opacities the reset left.
    cfg = replace(cfg, checkpoint_every=51, checkpoint_dir=str(tmp_path))
    seen: dict[int, torch.Tensor] = {}

    def grab(rec: dict) -> None:
        if rec["step"] == 50:
            seen[50] = load_checkpoint(tmp_path / "checkpoint.npz")["params"]["opacities"]

    res = train_gaussians(start, views, cfg, scene_extent=_extent(views), progress=grab)
    events = res.stats["densification_events"]
    refine_steps = sorted({s for s, kind, _ in events if kind in ("clone", "split", "prune")})
    # gsplat's rule: refine at step > start, step % every == 0, step < stop.
    assert refine_steps == [40, 60, 80]
    assert [s for s, kind, _ in events if kind == "reset"] == [50]
    totals = res.stats["densification_totals"]
    assert totals["clone"] > 0 and totals["split"] > 0 and totals["prune"] >= 5 and totals["reset"] == 1
    prune_at_40 = [n for s, kind, n in events if kind == "prune" and s == 40][0]
    assert prune_at_40 >= 5

    # The Gaussian count changes only at refinement steps, by clones + splits - prunes.
    counts = [len(start)] + [h["n_gaussians"] for h in res.history]
    for step in range(len(res.history)):
        delta = counts[step + 1] - counts[step]
        if step in refine_steps:
            grown = sum(n for s, k, n in events if s == step and k in ("clone", "split"))
            pruned = sum(n for s, k, n in events if s == step and k == "prune")
            assert delta == grown - pruned
        else:
            assert delta == 0, f"count changed at step {step}"

    # Opacity reset: after step 50 every opacity is clamped to 2 * prune_opa.
    opa = torch.sigmoid(seen[50])
    assert float(opa.max()) <= 2 * cfg.prune_opa + 1e-6
    hist = {h["step"]: h for h in res.history}
    assert float(torch.sigmoid(start.opacities).max()) > 0.05  # so the clamp really changed something
    assert hist[51]["n_gaussians"] == hist[50]["n_gaussians"]


@pytest.mark.parametrize("absgrad", [True, False])
def test_densification_statistics_are_gsplat_s_bit_for_bit(tiny_scene, absgrad: bool) -> None:
    """RadiantDefaultStrategy gathers the screen-space statistics with one native pass over the
    radii instead of gsplat's boolean-mask indexing; the state after several steps is gsplat's."""
    from gsplat.strategy import DefaultStrategy

    from radiant.render import rasterize
    from radiant.train.densify import RadiantDefaultStrategy

    model, views, _ = tiny_scene
    params = model.as_params()
    kw = dict(refine_start_iter=100, absgrad=absgrad, refine_scale2d_stop_iter=50)  # statistics only
    ours, theirs = RadiantDefaultStrategy(**kw), DefaultStrategy(**kw)
    s_ours, s_theirs = ours.initialize_state(), theirs.initialize_state()
    for step, view in enumerate(views[:4]):
        render, _alpha, info = rasterize(
            params["means"], params["quats"], torch.exp(params["scales"]), torch.sigmoid(params["opacities"]),
            params["sh0"], torch.as_tensor(view.camera.viewmat, dtype=torch.float32)[None],
            torch.as_tensor(view.camera.K, dtype=torch.float32)[None], view.camera.width, view.camera.height,
            sh_degree=1, sh_rest=params["shN"], backend="native", absgrad=absgrad)
        info["means2d"].retain_grad()
        render.mean().backward()
        for strategy, state in ((ours, s_ours), (theirs, s_theirs)):
            strategy.step_post_backward(params, {}, state, step, info, packed=False)
    assert 0 < int((s_theirs["count"] > 0).sum()) <= len(model)
    for key in ("grad2d", "count", "radii"):
        assert torch.equal(s_ours[key], s_theirs[key]), key


def test_absgrad_densifies_by_the_absolute_gradient(tiny_scene) -> None:
    """absgrad=True accumulates |per-pixel gradients|, which is >= the plain gradient's norm, so at the
    same threshold it grows at least as many Gaussians at the first refinement, and strictly more here."""
    start, views, cfg = _densify_setup(tiny_scene)
    cfg = replace(cfg, iters=41, grow_grad2d=0.01)

    def grown(config: TrainConfig) -> int:
        res = train_gaussians(start, views, config, scene_extent=_extent(views))
        return sum(n for s, k, n in res.stats["densification_events"] if s == 40 and k in ("clone", "split"))

    plain, absolute = grown(cfg), grown(replace(cfg, absgrad=True))
    assert absolute > plain


def test_opacity_reg_lowers_the_opacities_and_bad_weights_are_errors(tiny_scene) -> None:
    model, views, _truth = tiny_scene
    cfg = TrainConfig(iters=60, densify=False, **BASE)

    def mean_opacity(config: TrainConfig) -> float:
        res = train_gaussians(model, views, config, scene_extent=_extent(views))
        return float(res.model.activated_opacities().mean())

    plain, regularised = mean_opacity(cfg), mean_opacity(replace(cfg, opacity_reg=0.5))
    assert regularised < plain - 0.02
    with pytest.raises(ValueError, match="opacity_reg"):
        TrainConfig(opacity_reg=-0.1)


def test_visible_adam_leaves_what_the_view_does_not_see_where_it_was() -> None:
    """Two cameras over two patches, each seeing one: after a step on one view, the next step on
    the other moves the first patch under torch's Adam (its momentum) but not under visible_adam,
    and the patch the second view sees gets the same update either way."""
    import numpy as np
    from train_scenes import init_model, look_at, render_images

    g = torch.Generator().manual_seed(3)
    pts = (torch.rand(200, 3, generator=g) - 0.5) * torch.tensor([0.8, 0.8, 0.2])
    pts[:, 0] += torch.where(torch.arange(200) % 2 == 0, -2.0, 2.0)
    truth = GaussianModel.from_points(pts.numpy(), torch.rand(200, 3, generator=g).numpy(), sh_degree=1,
                                      init_opacity=0.9)
    cams = [look_at(f"{s}.png", np.array([x, 0.0, 3.0]), np.array([x, 0.0, 0.0]), 32, 24, fov_deg=40.0)
            for s, x in (("west", -2.0), ("east", 2.0))]
    views = [TrainView(c, img) for c, img in zip(cams, render_images(truth, cams), strict=True)]
    model = init_model(truth, n=60)
    west = model.means[:, 0] < 0
    cfg = TrainConfig(iters=2, densify=False, spatial_order=False, **BASE)  # rows stay where they were
    one = train_gaussians(model, views, cfg, scene_extent=_extent(views), until=1).model
    dense = train_gaussians(model, views, cfg, scene_extent=_extent(views)).model
    visible = train_gaussians(model, views, replace(cfg, visible_adam=True), scene_extent=_extent(views)).model
    first = west if not torch.equal(one.means[west], model.means[west]) else ~west
    assert torch.equal(one.means[~first], model.means[~first])  # the first view saw one patch only
    assert not torch.equal(dense.means[first], one.means[first])
    for name, value in visible.tensors().items():
        assert torch.equal(value[first], one.tensors()[name][first]), name
        assert torch.equal(value[~first], dense.tensors()[name][~first]), name


def test_spatial_order_trains_the_same_gaussians_in_another_row_order(tiny_scene) -> None:
    """Without densification the Morton order only permutes the rows: each Gaussian ends where the
    unordered run puts it (the order enters no sum of the step; a Gaussian that moves between a
    16-lane block and the scalar tail of the SH and projection loops rounds differently, ~1e-6)."""
    from radiant.gaussians import spatial_order

    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=60, densify=False, sh_increase_every=20, **BASE)
    plain = train_gaussians(model, views, replace(cfg, spatial_order=False), scene_extent=_extent(views)).model
    ordered = train_gaussians(model, views, cfg, scene_extent=_extent(views)).model
    perm = spatial_order(model.with_sh_degree(1).means)
    assert not torch.equal(perm, torch.arange(len(model)))
    for name, value in ordered.tensors().items():
        torch.testing.assert_close(value, plain.tensors()[name][perm], rtol=1e-4, atol=1e-5)


def test_reorder_moves_each_gaussian_with_its_moments_and_statistics() -> None:
    from radiant.train.densify import reorder
    from radiant.train.state import make_optimizers

    g = torch.Generator().manual_seed(0)
    model = GaussianModel.from_points(torch.rand(50, 3, generator=g), torch.rand(50, 3, generator=g), sh_degree=1)
    params = model.as_params()
    opts = make_optimizers(params, TrainConfig(**BASE), 1.0)
    for p in params.values():
        p.grad = torch.randn(p.shape, generator=g)
    for o in opts.values():
        o.step()
    state = {"grad2d": torch.rand(50, generator=g), "count": torch.arange(50.0), "radii": None, "scene_scale": 1.0}
    before = {k: (p.detach().clone(), opts[k].state[p]["exp_avg"].clone()) for k, p in params.items()}
    grad2d = state["grad2d"].clone()
    perm = torch.randperm(50, generator=g)
    reorder(params, opts, state, perm)
    for k, p in params.items():
        assert torch.equal(p.detach(), before[k][0][perm])
        assert opts[k].param_groups[0]["params"][0] is p
        assert torch.equal(opts[k].state[p]["exp_avg"], before[k][1][perm])
        assert float(opts[k].state[p]["step"]) == 1.0
        assert len(opts[k].state) == 1
    assert torch.equal(state["grad2d"], grad2d[perm]) and torch.equal(state["count"], torch.arange(50.0)[perm])
    assert state["radii"] is None and state["scene_scale"] == 1.0


def test_resume_is_bit_exact(tiny_scene, tmp_path: Path) -> None:
    start, views, cfg = _densify_setup(tiny_scene)
    cfg = replace(cfg, iters=60, densify_start=10, densify_every=10, densify_stop=50, opacity_reset_every=30,
                  background="random", sh_increase_every=20)
    full = train_gaussians(start, views, cfg, scene_extent=_extent(views))
    assert full.stats["densification_totals"]["split"] + full.stats["densification_totals"]["clone"] > 0

    class Interrupt(Exception):
        pass

    def stop_at_30(rec: dict) -> None:
        if rec["step"] == 29:
            raise Interrupt

    ck = replace(cfg, checkpoint_every=30, checkpoint_dir=str(tmp_path))
    with pytest.raises(Interrupt):
        train_gaussians(start, views, ck, scene_extent=_extent(views), progress=stop_at_30)
    assert load_checkpoint(tmp_path / "checkpoint.npz")["step"] == 30
    resumed = train_gaussians(start, views, ck, scene_extent=_extent(views), resume=tmp_path / "checkpoint.npz")
    assert resumed.stats["resumed_from_step"] == 30
    for name, a in full.model.tensors().items():
        b = getattr(resumed.model, name)
        assert a.shape == b.shape and torch.equal(a, b), name
    assert [h["loss"] for h in full.history] == [h["loss"] for h in resumed.history]
    assert full.stats["densification_events"] == resumed.stats["densification_events"]
    # The final checkpoint is the finished run.
    assert load_checkpoint(tmp_path)["step"] == 60


def test_a_checkpoint_from_before_a_new_field_resumes(tiny_scene, tmp_path: Path) -> None:
    """A configuration field added after a checkpoint was written (there: absent) counts as its
    default, which keeps the older behaviour; any other difference is still refused."""
    import json

    from radiant.train.checkpoint import save_checkpoint

    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=20, densify=False, **BASE)
    full = train_gaussians(model, views, cfg, scene_extent=_extent(views))
    ck = replace(cfg, checkpoint_every=10, checkpoint_dir=str(tmp_path))

    def stop_at_10(rec: dict) -> None:
        if rec["step"] == 9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_gaussians(model, views, ck, scene_extent=_extent(views), progress=stop_at_10)
    data = load_checkpoint(tmp_path)
    for where in (data, data["fingerprint"]):
        older = json.loads(where["config"])
        del older["visible_adam"]  # as a checkpoint of session 18's code holds it
        where["config"] = json.dumps(older, sort_keys=True)
    save_checkpoint(tmp_path / "checkpoint.npz", {k: v for k, v in data.items() if k not in ("format", "version")})
    resumed = train_gaussians(model, views, ck, scene_extent=_extent(views), resume=tmp_path)
    assert all(torch.equal(a, getattr(resumed.model, k)) for k, a in full.model.tensors().items())
    with pytest.raises(CheckpointError, match=r"differs in \['visible_adam'\]"):
        train_gaussians(model, views, replace(ck, visible_adam=True), scene_extent=_extent(views), resume=tmp_path)


def test_until_trains_the_first_steps_of_the_full_schedule(tiny_scene, tmp_path: Path) -> None:
    """``until`` stops the run after that many steps of its schedule, unchanged: the same steps as
    the whole run's first ones, and its checkpoint resumes to the whole run."""
    start, views, cfg = _densify_setup(tiny_scene)
    full = train_gaussians(start, views, cfg, scene_extent=_extent(views))
    ck = replace(cfg, checkpoint_dir=str(tmp_path))
    part = train_gaussians(start, views, ck, scene_extent=_extent(views), until=90)
    assert part.steps == 90 and len(part.history) == 90
    assert [h["loss"] for h in part.history] == [h["loss"] for h in full.history[:90]]
    assert len(part.model) == full.history[89]["n_gaussians"]
    assert part.stats["densification_events"] == [e for e in full.stats["densification_events"] if e[0] < 90]
    resumed = train_gaussians(start, views, ck, scene_extent=_extent(views), resume=tmp_path / "checkpoint.npz")
    for name, a in full.model.tensors().items():
        assert torch.equal(a, getattr(resumed.model, name)), name
    assert train_gaussians(start, views, cfg, scene_extent=_extent(views), until=500).steps == 120  # at most the run
    with pytest.raises(ValueError, match="until"):
        train_gaussians(start, views, cfg, scene_extent=_extent(views), until=-1)


def test_mismatched_or_corrupt_checkpoints_are_clear_errors(tiny_scene, tmp_path: Path) -> None:
    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=10, densify=False, checkpoint_dir=str(tmp_path), **BASE)
    train_gaussians(model, views, cfg, scene_extent=_extent(views))
    ckpt = tmp_path / "checkpoint.npz"
    ext = _extent(views)
    with pytest.raises(CheckpointError, match="different configuration.*ssim_lambda"):
        train_gaussians(model, views, replace(cfg, ssim_lambda=0.5), scene_extent=ext, resume=ckpt)
    with pytest.raises(CheckpointError, match="other training views"):
        train_gaussians(model, views[:-1], cfg, scene_extent=ext, resume=ckpt)
    with pytest.raises(CheckpointError, match="different initial model"):
        train_gaussians(model.select(torch.arange(10)), views, cfg, scene_extent=ext, resume=ckpt)
    with pytest.raises(CheckpointError, match="scene extent"):
        train_gaussians(model, views, cfg, scene_extent=ext * 2, resume=ckpt)
    # Runtime-only settings may differ.
    train_gaussians(model, views, replace(cfg, num_threads=1, checkpoint_every=5), scene_extent=ext, resume=ckpt)

    bad = tmp_path / "bad.pt"
    bad.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        train_gaussians(model, views, cfg, scene_extent=ext, resume=bad)
    junk = tmp_path / "junk.pt"
    torch.save({"hello": 1}, junk)  # a torch archive (the format before 2026-12-25): never unpickled
    with pytest.raises(CheckpointError, match="older, pickled format"):
        load_checkpoint(junk)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))  # an archive of ours' kind, but no checkpoint
    with pytest.raises(CheckpointError, match="not a readable training checkpoint"):
        load_checkpoint(other)
    np.savez(other, structure=np.frombuffer(b'{"hello": 1}', dtype=np.uint8))
    with pytest.raises(CheckpointError, match="not a Radiant training checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    ply = tmp_path / "model.ply"  # the model given for the checkpoint, a user's slip
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nend_header\n")
    with pytest.raises(CheckpointError, match=r"not a Radiant training checkpoint \(it is a PLY model") as info:
        load_checkpoint(ply)
    assert "weights_only" not in str(info.value)


def test_bad_training_inputs_are_value_errors(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=2, densify=False, **BASE)
    with pytest.raises(ValueError, match="no training views"):
        train_gaussians(model, [], cfg, scene_extent=1.0)
    wrong = [TrainView(views[0].camera, views[0].image[:-1])]
    with pytest.raises(ValueError, match="does not match the camera"):
        train_gaussians(model, wrong, cfg, scene_extent=1.0)
    with pytest.raises(ValueError, match="no Gaussians"):
        train_gaussians(GaussianModel.empty(1), views, cfg, scene_extent=1.0)
    with pytest.raises(ValueError, match="scene_extent"):
        train_gaussians(model, views, cfg, scene_extent=math.nan)


def test_same_seed_repeats_and_other_seed_differs(tiny_scene) -> None:
    model, views, _ = tiny_scene
    cfg = TrainConfig(iters=12, densify=False, background="random", **BASE)
    a = train_gaussians(model, views, cfg, scene_extent=_extent(views))
    b = train_gaussians(model, views, cfg, scene_extent=_extent(views))
    c = train_gaussians(model, views, replace(cfg, seed=1), scene_extent=_extent(views))
    assert torch.equal(a.model.means, b.model.means)
    assert not torch.equal(a.model.means, c.model.means)
    # Each epoch visits every view once.
    order = [h["view"] for h in a.history[: len(views)]]
    assert sorted(order) == sorted(v.camera.name for v in views)


def test_render_views_and_evaluate_quantise_like_png(tiny_scene) -> None:
    from radiant.train import quantized, render_views, to_uint8

    model, views, truth = tiny_scene
    cams = [v.camera for v in views]
    renders = render_views(truth, cams, background=(1.0, 1.0, 1.0), backend="native")
    assert renders.shape == (len(cams), cams[0].height, cams[0].width, 3)
    assert float(renders.min()) >= 0.0 and float(renders.max()) <= 1.0
    q = to_uint8(renders)
    assert q.dtype.name == "uint8" and torch.equal(quantized(renders), torch.from_numpy(q.astype("float32") / 255))
    # evaluate quantises its renders exactly as these references were quantised: a perfect score.
    m = evaluate(truth, cams, [quantized(r) for r in render_views(truth, cams)], with_lpips=False)
    assert m["n_views"] == len(cams) and m["psnr"] == float("inf")
    with pytest.raises(ValueError, match="different image sizes"):
        render_views(truth, [cams[0], cams[1].scaled(0.5)])
    with pytest.raises(ValueError, match="2 cameras but 1 images"):
        evaluate(truth, cams[:2], [views[0].image])
