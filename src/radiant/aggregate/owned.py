"""Aggregation that costs what it must (issue 17): own, retrain the overlap, compact.

1. **Own** (:mod:`radiant.aggregate.ownership`): where parts' cameras overlap on the ground,
   each Gaussian is kept from one part only; nothing another part does not cover is dropped.
2. **Retrain the overlap** (:mod:`radiant.aggregate.refine`): the model is optimised on the
   synthetic views whose footprints meet the ground two or more parts see, rendered by each part
   alone at its own cameras (from both sides of every seam). Every Gaussian those views see is
   trainable, wherever it lies: a floater that one part's training left in front of another
   part's cameras must give way to that part's views (frozen because its ground position was
   outside the overlap, it cost a System 2 region 1.7 dB and the global model 4 dB); a Gaussian no
   retraining view sees gets no gradient and stays as its part trained it. Epochs by the stopping
   rule on the synthetic-view loss, at most ``epochs``.
3. **Compact** (:mod:`radiant.aggregate.compact`): remove what no synthetic view needs, within a
   stated per-pixel tolerance, checked on every part's cameras.

Synthetic views are rendered only for the cameras retraining uses, once per set of parts (the
caller's :class:`~radiant.aggregate.strategy.ViewsCache`). No image is read anywhere: the
targets are renderings of models, and coverage is computed from cameras.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from radiant.aggregate.compact import Compaction, compact
from radiant.aggregate.ownership import Ownership, owned_model, ownership
from radiant.aggregate.refine import Refinement, refine
from radiant.aggregate.retrain import AggregateConfig, AggregationPart, SyntheticViews, render_synthetic_views
from radiant.gaussians import GaussianModel

ViewsFor = Callable[[Sequence[AggregationPart]], SyntheticViews]


@dataclass(frozen=True)
class OwnedFusion:
    model: GaussianModel
    gaussians_in: int
    own: Ownership
    trainable: int
    """Gaussians the retraining views saw (every Gaussian is trainable; the rest got no gradient)."""
    views: int
    """Synthetic views retraining used."""
    views_total: int
    """Cameras of all parts (what the paper's retraining would use)."""
    refinement: Refinement
    compaction: Compaction
    render_s: float
    retrain_s: float
    own_s: float
    compact_s: float

    @property
    def seconds(self) -> float:
        return self.own_s + self.render_s + self.retrain_s + self.compact_s

    @property
    def removed(self) -> int:
        """Gaussians in minus out: dropped by ownership, then removed by compaction."""
        return self.gaussians_in - len(self.model)

    def report(self) -> dict:
        """Counts, seconds and the stopping rule's record (no part is named: it crosses a tier)."""
        r = self.refinement
        return {"gaussians_in": self.gaussians_in, "dropped_by_ownership": self.own.dropped,
                "trainable": self.trainable, "views": self.views, "views_total": self.views_total,
                "epochs": r.epochs, "steps": r.steps, "stopped": r.stopped, "epoch_losses": list(r.epoch_losses),
                "compacted_transparent": self.compaction.transparent, "compacted_unseen": self.compaction.unseen,
                "compact_tolerance": self.compaction.tolerance, "gaussians_out": len(self.model),
                "own_s": self.own_s, "render_s": self.render_s, "retrain_s": self.retrain_s,
                "compact_s": self.compact_s}


def retraining_parts(parts: Sequence[AggregationPart], own: Ownership, config: AggregateConfig
                     ) -> list[AggregationPart]:
    """Each part with only the cameras retraining uses: those with at least ``view_overlap_share``
    of their footprint in the overlap, and any footprint in it (all of them under ``retrain="all"``)."""
    if config.retrain == "all":
        return list(parts)
    out = []
    for part, cov in zip(parts, own.coverages, strict=True):
        if not cov.footprints:  # an empty part covers nothing and has nothing to show
            out.append(AggregationPart(part.name, part.model, ()))
            continue
        share = config.view_overlap_share
        cams = tuple(c for c, fp in zip(part.cameras, cov.footprints, strict=True)
                     if fp.intersects(own.overlap) and (a := fp.intersection(own.overlap).area) > 0
                     and a >= share * fp.area)
        out.append(AggregationPart(part.name, part.model, cams))
    return out


def fuse_owned(parts: Sequence[AggregationPart], config: AggregateConfig, up: np.ndarray, *,
               views_for: ViewsFor | None = None, progress: Callable[[dict], None] | None = None) -> OwnedFusion:
    """Own, retrain the overlap, compact (see the module docstring). ``views_for`` renders (or
    fetches) the synthetic views of a list of parts at their cameras."""
    from radiant.train import scene_extent_of

    if not parts:
        raise ValueError("aggregate: no parts to fuse")
    t0 = time.perf_counter()
    own = ownership(parts, up)
    if config.ownership == "none":
        own = Ownership(own.frame, own.coverages, [np.ones(len(p.model), dtype=bool) for p in parts], own.overlap)
    model = owned_model(parts, own)
    trainable = torch.ones(len(model), dtype=torch.bool)  # the views choose what moves (docstring, 2.)
    chosen = retraining_parts(parts, own, config)
    own_s = time.perf_counter() - t0
    n_in = sum(len(p.model) for p in parts)
    all_cams = [c for p in parts if len(p.model) for c in p.cameras]
    render_s = 0.0
    train_views: list = []
    if config.epochs > 0 and len(model) and bool(trainable.any()):
        views = (views_for or (lambda ps: render_synthetic_views(ps, config.background, config.backend)))(chosen)
        render_s = views.seconds
        train_views = views.train_views()
    ref = refine(model, train_views, trainable, config, scene_extent=scene_extent_of(all_cams), progress=progress) \
        if len(model) else Refinement(model, 0, 0)
    t1 = time.perf_counter()
    comp = compact(ref.model, all_cams, config.compact_tol, config.backend)
    compact_s = time.perf_counter() - t1
    return OwnedFusion(comp.model.detach(), n_in, own, ref.seen, len(train_views), len(all_cams),
                       ref, comp, render_s, ref.seconds, own_s, compact_s)
