"""Fusion strategies: one object per mode, called the same way by an edge and by the cloud.

As in Flower, the strategy is the policy (which region each part is cut to; how aggregation
retrains) and the math stays in :mod:`radiant.aggregate.merge` and
:mod:`radiant.aggregate.retrain`. A role builds its strategy with :func:`make_strategy` and calls
``strategy.fuse(parts)``; it never branches on the mode itself.

Synthetic views are rendered once per set of parts and kept in a :class:`ViewsCache` keyed by a
content digest of the parts' models and cameras (not by object identity, which does not survive a
process boundary), so the fusion experiment's variants share them.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.merge import CloudMergePolicy, EdgeMergePolicy, merge_models
from radiant.aggregate.retrain import (
    AggregateConfig,
    AggregationPart,
    SyntheticViews,
    aggregate_models,
    render_synthetic_views,
)
from radiant.data.ground import to_ground
from radiant.gaussians import GaussianModel

FusionMode = Literal["aggregate", "merge", "merge-footprint"]
FUSION_MODES: tuple[FusionMode, ...] = ("aggregate", "merge", "merge-footprint")


@dataclass(frozen=True)
class FusionOutput:
    model: GaussianModel
    seconds: float
    """Host time of the fusion, synthetic-view rendering included (even when the views came from the cache)."""
    render_s: float
    retrain_s: float
    mode: FusionMode
    gaussians_in: int
    pruned: int
    details: dict = field(default_factory=dict)
    """What the fusion did, in counts, so that Gaussians in and out reconcile: the owned
    aggregation's ownership, retraining views and epochs, stopping rule and compaction (issue 17);
    the paper's epochs, steps and transparent Gaussians pruned; a merge's Gaussians cut away."""


class FusionStrategy(Protocol):
    mode: FusionMode

    def fuse(self, parts: Sequence[AggregationPart]) -> FusionOutput: ...


def content_digest(parts: Sequence[AggregationPart], *extra: object) -> str:
    """SHA-256 of the parts' model tensors and cameras (and ``extra``): equal content, equal key."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p.name.encode())
        for k, t in p.model.tensors().items():
            h.update(k.encode())
            h.update(np.ascontiguousarray(t.detach().cpu().numpy()).tobytes())
        for c in p.cameras:
            h.update(f"{c.name}|{c.width}x{c.height}".encode())
            h.update(c.K.tobytes())
            h.update(c.viewmat.tobytes())
    h.update(repr(extra).encode())
    return h.hexdigest()


class ViewsCache:
    """Synthetic views by content digest (see module docstring)."""

    def __init__(self) -> None:
        self._views: dict[str, SyntheticViews] = {}
        self.hits = 0

    def get(self, parts: Sequence[AggregationPart], background: tuple[float, float, float],
            backend: str) -> SyntheticViews:
        key = content_digest(parts, background, backend)
        views = self._views.get(key)
        if views is None:
            views = self._views[key] = render_synthetic_views(parts, background, backend)
        else:
            self.hits += 1
        return views

    def __len__(self) -> int:
        return len(self._views)


class MergeStrategy:
    """Cut each part to its region (the policy says which), then concatenate."""

    mode: FusionMode = "merge"

    def __init__(self, policy: EdgeMergePolicy | CloudMergePolicy, up: np.ndarray) -> None:
        self.policy = policy
        self.up = np.asarray(up, dtype=np.float64)

    def cut_regions(self, parts: Sequence[AggregationPart]) -> dict[str, BaseGeometry]:
        if isinstance(self.policy, EdgeMergePolicy):
            xy = {p.name: to_ground(np.stack([c.center for c in p.cameras]), self.up) if p.cameras
                  else np.zeros((0, 2)) for p in parts}
            return self.policy.cut_regions(xy)
        return self.policy.cut_regions([p.name for p in parts])

    def fuse(self, parts: Sequence[AggregationPart]) -> FusionOutput:
        t0 = time.perf_counter()
        cuts = self.cut_regions(parts)
        model = merge_models([p.model for p in parts], [cuts[p.name] for p in parts], self.up)
        dt = time.perf_counter() - t0
        n_in = sum(len(p.model) for p in parts)
        return FusionOutput(model, dt, 0.0, dt, "merge", n_in, n_in - len(model),
                            {"gaussians_in": n_in, "dropped_by_cut": n_in - len(model), "gaussians_out": len(model)})


class FootprintMergeStrategy:
    """Keep each Gaussian from the part whose cameras' ground footprints are nearest it, then
    concatenate (:mod:`radiant.aggregate.ownership`; issue 13's fair merge baseline: unlike
    ``merge`` it needs no region polygon, only the parts' cameras, and never drops a Gaussian no
    other part covers)."""

    mode: FusionMode = "merge-footprint"

    def __init__(self, up: np.ndarray) -> None:
        self.up = np.asarray(up, dtype=np.float64)

    def fuse(self, parts: Sequence[AggregationPart]) -> FusionOutput:
        from radiant.aggregate.ownership import owned_model, ownership

        t0 = time.perf_counter()
        own = ownership(parts, self.up)
        model = owned_model(parts, own)
        dt = time.perf_counter() - t0
        n_in = sum(len(p.model) for p in parts)
        return FusionOutput(model, dt, 0.0, dt, "merge-footprint", n_in, own.dropped,
                            {"gaussians_in": n_in, "dropped_by_ownership": own.dropped, "gaussians_out": len(model)})


class AggregateStrategy:
    """Concatenate and retrain on synthetic views (paper §III-D); by default with issue 17's
    ownership, overlap retraining with a stopping rule, and compaction
    (:mod:`radiant.aggregate.owned`); ``AggregateConfig.paper_defaults()`` is the paper's."""

    mode: FusionMode = "aggregate"

    def __init__(self, config: AggregateConfig, views_cache: ViewsCache | None = None,
                 progress: Callable[[dict], None] | None = None, up: np.ndarray | None = None) -> None:
        self.config = config
        self.views_cache = views_cache
        self.progress = progress
        self.up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)

    def fuse(self, parts: Sequence[AggregationPart]) -> FusionOutput:
        cfg = self.config
        if not cfg.paper:
            return self._fuse_owned(parts)
        views = None
        if self.views_cache is not None and cfg.epochs > 0:
            views = self.views_cache.get(parts, cfg.background, cfg.backend)
        t0 = time.perf_counter()
        agg = aggregate_models(parts, cfg, views=views, progress=self.progress or False)
        # views rendered once and cached still count, so the time is that of a real run
        dt = time.perf_counter() - t0 + (agg.render_s if views is not None else 0.0)
        return FusionOutput(agg.model, dt, agg.render_s, agg.retrain_s, "aggregate", agg.gaussians_in, agg.pruned,
                            {"gaussians_in": agg.gaussians_in, "epochs": agg.epochs, "steps": agg.steps,
                             "views": agg.n_views, "pruned_transparent": agg.pruned, "gaussians_out": len(agg.model)})

    def _fuse_owned(self, parts: Sequence[AggregationPart]) -> FusionOutput:
        from radiant.aggregate.owned import fuse_owned

        cfg = self.config
        cache = self.views_cache

        def views_for(ps: Sequence[AggregationPart]) -> SyntheticViews:
            if cache is None:
                return render_synthetic_views(ps, cfg.background, cfg.backend)
            return cache.get(ps, cfg.background, cfg.backend)

        out = fuse_owned(parts, cfg, self.up, views_for=views_for, progress=self.progress)
        # views rendered once and cached still count (render_s is their rendering time), so the
        # time is that of a real run
        return FusionOutput(out.model, out.seconds, out.render_s, out.retrain_s, "aggregate", out.gaussians_in,
                            out.removed, out.report())


def make_strategy(mode: FusionMode, *, aggregation: AggregateConfig, merge_policy: EdgeMergePolicy | CloudMergePolicy,
                  up: np.ndarray, views_cache: ViewsCache | None = None,
                  progress: Callable[[dict], None] | None = None) -> FusionStrategy:
    """The strategy for ``mode`` (``merge_policy`` is used by ``merge`` only; ``merge-footprint``
    needs only the parts' cameras; ``progress`` receives each retraining step's record)."""
    if mode == "merge":
        return MergeStrategy(merge_policy, up)
    if mode == "merge-footprint":
        return FootprintMergeStrategy(up)
    if mode == "aggregate":
        return AggregateStrategy(aggregation, views_cache, progress, up)
    raise ValueError(f"unknown fusion mode {mode!r} (one of {', '.join(FUSION_MODES)})")

