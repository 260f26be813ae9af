"""gsplat's DefaultStrategy runs on CPU with the native backend's info dict."""

from __future__ import annotations

import torch
from gsplat.strategy import DefaultStrategy
from render_scenes import random_scene

from radiant.render import rasterize


def test_default_strategy_post_backward_on_cpu() -> None:
    scene = random_scene(90, n=300, C=2, sh_degree=1)
    n = scene.means.shape[0]
    params = torch.nn.ParameterDict(
        {
            "means": scene.means.clone(),
            "quats": scene.quats.clone(),
            "scales": scene.scales.log(),
            "opacities": torch.logit(scene.opacities.clamp(1e-4, 1 - 1e-4)),
            "sh0": scene.colors[:, :1].clone(),
            "shN": scene.colors[:, 1:].clone(),
        }
    )
    optimizers = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    strategy = DefaultStrategy(
        refine_start_iter=0, refine_every=2, grow_grad2d=1e-12, prune_opa=0.005, absgrad=False
    )
    strategy.check_sanity(params, optimizers)
    state = strategy.initialize_state(scene_scale=1.0)
    for step in (1, 2):
        render, _, info = rasterize(
            params["means"], params["quats"], params["scales"].exp(), torch.sigmoid(params["opacities"]),
            torch.cat([params["sh0"], params["shN"]], dim=1), scene.viewmats, scene.Ks, scene.width,
            scene.height, sh_degree=1, backend="native",
        )  # fmt: skip
        strategy.step_pre_backward(params, optimizers, state, step, info)
        render.mean().backward()
        if step == 1:
            grads = info["means2d"].grad.clone()
            grads[..., 0] *= scene.width / 2.0 * 2
            grads[..., 1] *= scene.height / 2.0 * 2
            sel = (info["radii"] > 0).all(-1)
            expect = torch.zeros(n).index_add_(0, torch.where(sel)[1], grads[sel].norm(dim=-1))
            expect_count = sel.sum(0).float()
        strategy.step_post_backward(params, optimizers, state, step, info)
        if step == 1:
            torch.testing.assert_close(state["grad2d"], expect)
            torch.testing.assert_close(state["count"], expect_count)
            assert state["count"].max() == 2  # seen in both cameras
        for opt in optimizers.values():
            opt.step()
            opt.zero_grad()
    # step 2 refined: every seen Gaussian had a gradient above the threshold -> grown, faint ones pruned
    assert len(params["means"]) > n
    assert (torch.sigmoid(params["opacities"]) >= 0.005).all()
    assert all(len(p) == len(params["means"]) for p in params.values())
    assert state["grad2d"].sum() == 0  # reset after refinement


def test_gsplat_default_strategy_never_resets_so_ours_does() -> None:
    """Why ``RadiantDefaultStrategy`` resets opacities itself: gsplat 1.5.3's reset test,
    ``step % reset_every == 0 & step > 0``, parses as ``step % reset_every == (0 & step) > 0`` and is
    never true. At a reset step (before any refinement) gsplat's strategy leaves the opacities as they
    are and ours clamps them to ``2 * prune_opa``; should a gsplat upgrade fix it, the first half fails
    and the double reset is to be removed."""
    from radiant.train.densify import RadiantDefaultStrategy

    scene = random_scene(91, n=200, C=1, sh_degree=0)
    kept = {}
    for strategy_cls in (DefaultStrategy, RadiantDefaultStrategy):
        params = torch.nn.ParameterDict({
            "means": scene.means.clone(), "quats": scene.quats.clone(), "scales": scene.scales.log(),
            "opacities": torch.logit(scene.opacities.clamp(0.2, 0.9)), "sh0": scene.colors.clone(),
            "shN": torch.zeros(len(scene.means), 0, 3),
        })
        optimizers = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
        strategy = strategy_cls(refine_start_iter=10**6, refine_stop_iter=100, reset_every=2, prune_opa=0.005)
        state = strategy.initialize_state(scene_scale=1.0)
        before = params["opacities"].detach().clone()
        render, _, info = rasterize(
            params["means"], params["quats"], params["scales"].exp(), torch.sigmoid(params["opacities"]),
            params["sh0"], scene.viewmats, scene.Ks, scene.width, scene.height, sh_degree=0, backend="native",
        )  # fmt: skip
        strategy.step_pre_backward(params, optimizers, state, 2, info)
        render.mean().backward()
        strategy.step_post_backward(params, optimizers, state, 2, info)
        kept[strategy_cls.__name__] = (before, params["opacities"].detach().clone())
    before, after = kept["DefaultStrategy"]
    assert torch.equal(after, before)  # gsplat: no reset at its reset step
    before, after = kept["RadiantDefaultStrategy"]
    assert torch.sigmoid(before).min() > 0.1
    assert torch.sigmoid(after).max() <= 2 * 0.005 + 1e-6
