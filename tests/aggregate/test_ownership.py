"""Ownership keeps each Gaussian at most once where parts overlap and never drops one that no other
part covers; merge-footprint is that rule alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from radiant.aggregate.ownership import ground_xy, owned_model, owners, ownership
from radiant.aggregate.retrain import AggregationPart
from radiant.aggregate.strategy import FUSION_MODES, make_strategy
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel

UP = np.array([0.0, 0.0, 1.0])


def nadir(name: str, x: float, y: float, h: float = 10.0) -> Camera:
    # looking straight down: footprint = the square of half-width h * 50 / 50 = h around (x, y)
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ np.array([x, y, h])
    return Camera(name, np.array([[50.0, 0, 50], [0, 50.0, 50], [0, 0, 1]]), V, 100, 100)


def model_at(xy: np.ndarray) -> GaussianModel:
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1).astype(np.float32)
    return GaussianModel.from_points(pts, np.full((len(xy), 3), 0.5, np.float32), sh_degree=1)


def two_parts(seed: int) -> tuple[list[AggregationPart], np.ndarray]:
    """Part a looks at x in [-25, 5], part b at [-5, 25] (overlap [-5, 5]); each has Gaussians
    beyond its footprints too, and both hold the same 50 duplicated points."""
    rng = np.random.default_rng(seed)
    dup = rng.uniform([-30, -12], [30, 12], (50, 2))
    a = np.concatenate([rng.uniform([-30, -12], [10, 12], (400, 2)), dup])
    b = np.concatenate([rng.uniform([-10, -12], [30, 12], (300, 2)), dup])
    parts = [AggregationPart("a", model_at(a), (nadir("a0", -15, 0), nadir("a1", -5, 0))),
             AggregationPart("b", model_at(b), (nadir("b0", 5, 0), nadir("b1", 15, 0.5)))]
    return parts, dup


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ownership_drops_only_what_another_part_covers_and_keeps_each_place_once(seed: int) -> None:
    parts, dup = two_parts(seed)
    own = ownership(parts, UP)
    assert abs(own.frame.height) < 1e-6
    for p, part in enumerate(parts):
        xy = ground_xy(part.model, own.frame)
        covered, owner = owners(xy, own.coverages)
        others = np.delete(covered, p, axis=0).any(0)
        dropped = ~own.keep[p]
        assert not (dropped & ~others).any(), "dropped a Gaussian no other part covers"
        # where another part covers it, a kept Gaussian is its place's owner's
        assert (owner[own.keep[p] & others] == p).all()
    assert own.dropped > 0 and own.kept + own.dropped == sum(len(p.model) for p in parts)
    # the duplicated points: one copy wherever some part covers them, both only where none does
    _, dup_owner = owners(dup, own.coverages)
    copies = own.keep[0][-len(dup):].astype(int) + own.keep[1][-len(dup):].astype(int)
    assert (copies[dup_owner >= 0] == 1).all()
    assert (copies[dup_owner < 0] == 2).all()


def test_the_overlap_is_where_both_parts_look() -> None:
    parts, _ = two_parts(0)
    own = ownership(parts, UP)
    assert np.allclose(own.overlap.bounds, (-5, -10, 5, 10), atol=0.6)


def test_an_empty_part_claims_no_ground() -> None:
    parts, _ = two_parts(0)
    empty = AggregationPart("failed", GaussianModel.empty(1), (nadir("f0", 0, 0),))
    alone = ownership([parts[0], empty], UP)
    assert alone.keep[0].all() and alone.dropped == 0


def test_merge_footprint_is_ownership_alone() -> None:
    assert "merge-footprint" in FUSION_MODES and "merge" in FUSION_MODES
    parts, _ = two_parts(1)
    strategy = make_strategy("merge-footprint", aggregation=None, merge_policy=None, up=UP)  # type: ignore[arg-type]
    out = strategy.fuse(parts)
    expect = owned_model(parts, ownership(parts, UP))
    assert out.mode == "merge-footprint" and out.pruned == ownership(parts, UP).dropped
    assert torch.equal(out.model.means, expect.means)
    assert len(out.model) == sum(len(p.model) for p in parts) - out.pruned


def test_the_cli_offers_every_fusion_mode() -> None:
    from radiant.cli.run import FUSION_CHOICES

    assert FUSION_CHOICES == FUSION_MODES
