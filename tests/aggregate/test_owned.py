"""Compaction stays within its stated tolerance; overlap retraining leaves frozen Gaussians exactly as
they were and stops by its rule; aggregation reads no image."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch

from radiant.aggregate.compact import blend_weight_sums, compact
from radiant.aggregate.merge import CloudMergePolicy
from radiant.aggregate.refine import refine
from radiant.aggregate.retrain import AggregateConfig, AggregationPart
from radiant.aggregate.strategy import ViewsCache, make_strategy
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.train import TrainView, render_views

UP = np.array([0.0, 0.0, 1.0])
W, H = 32, 24


def nadir(name: str, x: float, y: float, h: float = 10.0) -> Camera:
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ np.array([x, y, h])
    return Camera(name, np.array([[16.0, 0, W / 2], [0, 16.0, H / 2], [0, 0, 1]]), V, W, H)


def ground_model(xy: np.ndarray, seed: int, scale: float = 0.8) -> GaussianModel:
    rng = np.random.default_rng(seed)
    pts = np.concatenate([xy, rng.uniform(-0.2, 0.2, (len(xy), 1))], axis=1).astype(np.float32)
    m = GaussianModel.from_points(pts, rng.uniform(0.05, 0.95, (len(xy), 3)).astype(np.float32), sh_degree=0,
                                  init_opacity=0.6)
    m.scales[:] = float(np.log(scale))
    return m


def test_compaction_never_removes_a_gaussian_that_changes_a_view_by_more_than_its_tolerance() -> None:
    rng = np.random.default_rng(0)
    cams = [nadir("c0", -2, 0), nadir("c1", 2, 0)]
    visible = ground_model(rng.uniform(-8, 8, (120, 2)), 1)
    # some nearly transparent, some far outside every view, some tiny: candidates for removal
    faint = ground_model(rng.uniform(-8, 8, (20, 2)), 2)
    faint.opacities[:] = -7.0  # sigmoid ~ 0.0009
    away = ground_model(rng.uniform(200, 300, (20, 2)), 3)
    tiny = ground_model(rng.uniform(-8, 8, (20, 2)), 4, scale=1e-3)
    model = GaussianModel.concatenate([visible, faint, away, tiny])
    tol = 0.01
    out = compact(model, cams, tol, backend="native")
    kept = {tuple(p) for p in out.model.means.numpy().round(6).tolist()}
    removed = [i for i, p in enumerate(model.means.numpy().round(6).tolist()) if tuple(p) not in kept]
    # what it says it removed is what it removed: the faint and the far ones at least (rows 120-159)
    assert len(removed) == len(model) - len(out.model) == out.transparent + out.unseen >= 40
    assert set(range(120, 160)) <= set(removed)
    full = render_views(model, cams, backend="native")
    for i in removed:
        keep = torch.ones(len(model), dtype=torch.bool)
        keep[i] = False
        without = render_views(model.select(keep), cams, backend="native")
        assert float((without - full).abs().max()) <= tol + 1e-5, f"removing Gaussian {i} changed a view too much"
    # and what it kept includes Gaussians whose removal does change a view
    assert (blend_weight_sums(out.model, cams, backend="native") > tol).any()


def test_compaction_with_zero_tolerance_removes_nothing() -> None:
    model = ground_model(np.random.default_rng(0).uniform(-8, 8, (30, 2)), 0)
    assert len(compact(model, [nadir("c", 0, 0)], 0.0).model) == len(model)


def _views(model: GaussianModel, cams: list[Camera]) -> list[TrainView]:
    return [TrainView(camera=c, image=im.contiguous()) for c, im in zip(cams, render_views(model, cams, backend="native"),
                                                                          strict=True)]


def _displaced(n: int, shift: float) -> tuple[GaussianModel, list[TrainView]]:
    """A model moved by ``shift`` and darkened, and the views of where it belongs (four nadir cameras)."""
    rng = np.random.default_rng(0)
    cams = [nadir(f"c{i}", x, 0) for i, x in enumerate((-3, -1, 1, 3))]
    target = ground_model(rng.uniform(-6, 6, (n, 2)), 1)
    t = target.detach()
    return GaussianModel(t.means + shift, t.scales, t.quats, t.opacities, t.sh0 * 0.5, t.shN), _views(target, cams)


def test_refine_keeps_frozen_gaussians_exactly_and_stops_by_its_rule() -> None:
    start, views = _displaced(80, 0.3)
    trainable = torch.zeros(len(start), dtype=torch.bool)
    trainable[::2] = True
    cfg = AggregateConfig(epochs=6, stop_rel=0.0, backend="native", num_threads=1)
    r = refine(start, views, trainable, cfg, scene_extent=5.0)
    assert r.epochs == 6 and r.stopped == "max_epochs" and len(r.epoch_losses) == 6
    for k, t in start.tensors().items():
        assert torch.equal(getattr(r.model, k)[~trainable], t[~trainable]), k
    assert not torch.equal(r.model.sh0[trainable], start.sh0[trainable])
    stopped = refine(start, views, trainable, AggregateConfig(epochs=6, stop_rel=0.9, backend="native",
                                                              num_threads=1), scene_extent=5.0)
    assert stopped.stopped == "converged" and stopped.epochs == 2


def test_refine_decays_its_learning_rates_from_lr_scale_to_lr_final_scale() -> None:
    start, views = _displaced(60, 0.2)
    trainable = torch.ones(len(start), dtype=torch.bool)

    def scales(cfg: AggregateConfig) -> tuple[list[float], object]:
        seen: list[float] = []
        r = refine(start, views, trainable, cfg, scene_extent=5.0, progress=lambda rec: seen.append(rec["lr_scale"]))
        return seen, r

    decayed, r = scales(AggregateConfig(epochs=3, stop_rel=0.0, lr_scale=8.0, lr_final_scale=1.0, backend="native",
                                        num_threads=1))
    assert len(decayed) == 3 * len(views) == r.steps  # type: ignore[attr-defined]
    assert decayed[0] == pytest.approx(8.0) and decayed[-1] == pytest.approx(1.0)
    ratios = np.diff(np.log(decayed))  # exponential: the same factor every step
    assert np.all(ratios < 0) and np.allclose(ratios, ratios[0])
    constant, _ = scales(AggregateConfig(epochs=1, stop_rel=0.0, lr_scale=2.0, lr_final_scale=None, backend="native",
                                         num_threads=1))
    assert constant == [2.0] * len(views)
    # the steps differ: a schedule that did not reach the optimiser would leave the same model
    _, r1 = scales(AggregateConfig(epochs=3, stop_rel=0.0, lr_scale=8.0, lr_final_scale=8.0, backend="native",
                                            num_threads=1))
    assert not torch.equal(r.model.means, r1.model.means)  # type: ignore[attr-defined]
    # the paper's aggregation keeps its constant late-stage rates
    paper = AggregateConfig.paper_defaults(epochs=2)
    assert paper.paper and paper.lr_scale == 1.0 and paper.lr_final_scale is None
    assert not AggregateConfig().paper
    for bad in ({"lr_scale": 0.0}, {"lr_final_scale": -1.0}):
        with pytest.raises(ValueError, match="lr_scale and lr_final_scale"):
            AggregateConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="aggregation backend must be auto, native or torch"):
        AggregateConfig(backend="gsplat")  # its retraining and compaction keep their tensors on the CPU


@pytest.fixture
def no_images(monkeypatch: pytest.MonkeyPatch) -> None:
    from radiant.data.images import ImageLoader

    def refuse(*_a, **_k):
        raise AssertionError("aggregation read an image")

    for name in ("load", "load_uint8"):
        monkeypatch.setattr(ImageLoader, name, refuse)
    import PIL.Image  # nor any image file by another way

    monkeypatch.setattr(PIL.Image, "open", refuse)


def test_aggregation_owns_retrains_the_overlap_and_reads_no_image(no_images: None) -> None:
    rng = np.random.default_rng(0)
    a = ground_model(rng.uniform(-12, 4, (150, 2)), 1)
    b = ground_model(rng.uniform(-4, 12, (150, 2)), 2)
    parts = [AggregationPart("a", a, (nadir("a0", -6, 0), nadir("a1", -2, 0))),
             AggregationPart("b", b, (nadir("b0", 2, 0), nadir("b1", 6, 0)))]
    cache = ViewsCache()
    cfg = AggregateConfig(epochs=3, backend="native", num_threads=1)
    out = make_strategy("aggregate", aggregation=cfg, merge_policy=None, up=UP, views_cache=cache).fuse(parts)  # type: ignore[arg-type]
    d = out.details
    assert d["dropped_by_ownership"] > 0 and 0 < d["trainable"] < d["gaussians_in"] - d["dropped_by_ownership"]
    assert 1 <= d["epochs"] <= 3 and len(d["epoch_losses"]) == d["epochs"]
    assert 0 < d["views"] <= d["views_total"] == 4
    assert len(out.model) == d["gaussians_out"] == d["gaussians_in"] - out.pruned
    assert len(cache) == 1
    again = make_strategy("aggregate", aggregation=cfg, merge_policy=None, up=UP, views_cache=cache).fuse(parts)  # type: ignore[arg-type]
    assert cache.hits == 1 and torch.equal(again.model.means, out.model.means)
    paper = make_strategy("aggregate", aggregation=AggregateConfig.paper_defaults(epochs=1, backend="native"),
                          merge_policy=None, up=UP).fuse(parts)  # type: ignore[arg-type]
    assert paper.gaussians_in == 300 and "stopped" not in paper.details  # the paper's: its epochs and pruning
    assert paper.details["gaussians_in"] - paper.details["pruned_transparent"] == paper.details["gaussians_out"]
    assert paper.details["epochs"] == 1 and paper.details["gaussians_out"] == len(paper.model)
    for mode, dropped in (("merge-footprint", "dropped_by_ownership"), ("merge", "dropped_by_cut")):
        policy = CloudMergePolicy({"a": shapely.box(-20, -20, 0, 20), "b": shapely.box(0, -20, 20, 20)})
        merged = make_strategy(mode, aggregation=cfg, merge_policy=policy, up=UP).fuse(parts)  # type: ignore[arg-type]
        d = merged.details  # Gaussians in and out reconcile for the merges too
        assert d["gaussians_in"] == 300 and d["gaussians_in"] - d[dropped] == d["gaussians_out"] == len(merged.model)


def test_gaussians_outside_the_overlap_that_a_retraining_view_sees_are_retrained(no_images: None) -> None:
    """Every Gaussian a retraining view sees may move, wherever its ground position lies (a floater
    of one part in front of another part's cameras must give way to that part's views; frozen
    because it lay outside the overlap it cost a System 2 region 1.7 dB); the ones no retraining
    view sees stay exactly as their part trained them, and the report counts the seen ones."""
    import shapely

    from radiant.aggregate.owned import fuse_owned
    from radiant.aggregate.ownership import ground_xy, ownership

    rng = np.random.default_rng(0)
    a = ground_model(rng.uniform(-12, 4, (150, 2)), 1)
    b = ground_model(rng.uniform(-4, 12, (150, 2)), 2)
    parts = [AggregationPart("a", a, (nadir("a0", -6, 0), nadir("a1", -2, 0))),
             AggregationPart("b", b, (nadir("b0", 2, 0), nadir("b1", 6, 0)))]
    cfg = AggregateConfig(epochs=2, backend="native", num_threads=1, compact_tol=0.0, stop_rel=0.0)
    own = ownership(parts, UP)
    kept_a = a.select(torch.as_tensor(own.keep[0]))
    out = fuse_owned(parts, cfg, UP)
    after_a = out.model.select(torch.arange(len(kept_a)))  # a's kept Gaussians come first, in order
    moved = (after_a.sh0 != kept_a.sh0).flatten(1).any(dim=1)
    xy = ground_xy(kept_a, own.frame)
    outside = torch.as_tensor(~shapely.contains_xy(own.overlap, xy[:, 0], xy[:, 1]))  # a's own ground
    assert bool(outside.any())
    assert bool((moved & outside).any())  # retrained although outside the overlap
    assert bool((~moved).any())  # and some no retraining view sees did not move
    moved_b = (out.model.select(torch.arange(len(kept_a), len(out.model))).sh0
               != b.select(torch.as_tensor(own.keep[1])).sh0).flatten(1).any(dim=1)
    # seen (in a view's frustum) is at least what moved (a seen Gaussian may still get no gradient)
    assert int(moved.sum() + moved_b.sum()) <= out.trainable < len(out.model)
    # the report counts exactly the Gaussians a retraining view sees, and every other one stays
    # exactly as its part trained it, in every parameter (compaction is off: compact_tol 0)
    from radiant.aggregate.owned import owned_model, retraining_parts
    from radiant.render import rasterize

    before = owned_model(parts, own)
    cams = [c for part in retraining_parts(parts, own, cfg) for c in part.cameras]
    viewmats = torch.stack([torch.as_tensor(c.viewmat, dtype=torch.float32) for c in cams])
    Ks = torch.stack([torch.as_tensor(c.K, dtype=torch.float32) for c in cams])
    _r, _a, info = rasterize(before.means, before.quats, before.activated_scales(), before.activated_opacities(),
                             before.colors(), viewmats, Ks, W, H, sh_degree=before.sh_degree, backend="native")
    seen = (info["radii"] > 0).all(-1).any(0)
    assert 0 < int(seen.sum()) < len(before) and len(out.model) == len(before)
    assert out.trainable == int(seen.sum())
    for name, t in before.tensors().items():
        assert torch.equal(getattr(out.model, name)[~seen], t[~seen]), name
