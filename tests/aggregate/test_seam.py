"""fuse_at_seam: old Gaussians outside the zone untouched; new models cropped to the zone."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch

from radiant.aggregate import seam
from radiant.aggregate.retrain import AggregateConfig, AggregationPart
from radiant.gaussians import GaussianModel


def model_at(xs: list[float]) -> GaussianModel:
    pts = np.array([[x, 0.0, 0.0] for x in xs])
    return GaussianModel.from_points(pts, np.full((len(xs), 3), 0.5))


def test_new_gaussians_outside_the_zone_are_dropped(monkeypatch: pytest.MonkeyPatch) -> None:
    """The paper's aggregation, the real one (a spy records what it is given): the parts carry no
    cameras, so it retrains nothing and concatenates."""
    seen: list[list[AggregationPart]] = []
    real = seam.aggregate_models

    def capture(parts, config, **kw):  # type: ignore[no-untyped-def]
        seen.append(list(parts))
        return real(parts, config, **kw)

    monkeypatch.setattr(seam, "aggregate_models", capture)
    zone = shapely.box(10.0, -5.0, 20.0, 5.0)
    up = np.array([0.0, 0.0, 1.0])
    old = model_at([0.0, 1.0, 12.0])  # two outside the zone, one inside
    new = AggregationPart("new-edge", model_at([11.0, 15.0, 3.0, 40.0]), ())
    out = seam.fuse_at_seam(old, [], [new], zone, up, 0.0, 100.0, AggregateConfig.paper_defaults(epochs=1))
    assert out.kept == 2 and out.retrained_old == 1
    assert out.new_in == 4 and out.dropped_new == 2
    kept_new = seen[0][1].model.means[:, 0].tolist()
    assert kept_new == pytest.approx([11.0, 15.0])
    assert torch.equal(out.model.means[:2], old.means[:2])  # the old ones outside, first and untouched
    assert len(out.model) == 2 + 1 + 2


def test_the_seam_is_fused_by_the_clouds_owned_aggregation(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the project's default aggregation the seam parts go through fuse_owned (ownership,
    overlap retraining, compaction), as a full run's cloud fuses; the paper's config keeps
    aggregate_models. Either way the old Gaussians outside the zone come first, untouched."""
    from radiant.aggregate.owned import fuse_owned as real_fuse_owned

    calls: list[str] = []
    real_paper = seam.aggregate_models

    def owned(parts, config, up, **kw):  # type: ignore[no-untyped-def]
        calls.append("owned")
        return real_fuse_owned(parts, config, up, **kw)

    def paper(parts, config, **kw):  # type: ignore[no-untyped-def]
        calls.append("paper")
        return real_paper(parts, config, **kw)

    monkeypatch.setattr(seam, "fuse_owned", owned)
    monkeypatch.setattr(seam, "aggregate_models", paper)
    zone = shapely.box(10.0, -5.0, 20.0, 5.0)
    up = np.array([0.0, 0.0, 1.0])
    old = model_at([0.0, 1.0, 12.0])
    new = AggregationPart("new-edge", model_at([11.0, 15.0, 40.0]), ())
    out = seam.fuse_at_seam(old, [], [new], zone, up, 0.0, 100.0, AggregateConfig(epochs=0, compact_tol=0.0))
    assert calls == ["owned"]
    assert out.kept == 2 and out.dropped_new == 1
    assert torch.equal(out.model.means[:2], old.means[:2])
    assert "dropped_by_ownership" in out.details  # the owned fusion's report, for latency.json
    paper_out = seam.fuse_at_seam(old, [], [new], zone, up, 0.0, 100.0, AggregateConfig.paper_defaults(epochs=1))
    assert calls == ["owned", "paper"]
    assert torch.equal(paper_out.model.means[:2], old.means[:2]) and paper_out.kept == 2
