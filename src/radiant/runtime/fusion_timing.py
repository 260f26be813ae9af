"""What a calibration times of the fusion (issue 12): the aggregation of a count's model, what a
Gaussian no view sees costs a retraining step, and the Gaussians ownership keeps per view.

:func:`radiant.runtime.cost_measurement.measure_count` calls these on each count's trained model;
the times are CPU seconds per thread (capped at the wall time), as the latency clock counts them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from radiant.aggregate.retrain import AggregateConfig, SyntheticViews
from radiant.data.camera import Camera
from radiant.runtime.roles.common import compute_threads

#: A calibration times at least this many of the aggregation's retraining steps (or all its epochs).
AGGREGATION_MIN_STEPS = 40


def aggregation_epochs(epochs: int, views: int) -> int:
    """How many of the aggregation's ``epochs`` a calibration count of ``views`` views retrains; the
    rest are continued at their time per epoch.

    The calibration times the paper's aggregation of one count's model (``aggregate_models``: every
    view, every epoch, no stopping rule): its synthetic views are rendered once and each epoch
    retrains a model of fixed size on all of them, so its time is the rendering plus ``epochs``
    times an epoch's. Timed whole, the edges' ten epochs were 14 % of System 1's calibration at the
    default scale (6.9 of 49.6 s; 4.1 s for its 19-image count alone). At least
    :data:`AGGREGATION_MIN_STEPS` steps keep an epoch's time well above the timer's noise."""
    if epochs <= 0:
        return epochs
    return min(epochs, max(1, math.ceil(AGGREGATION_MIN_STEPS / max(views, 1))))


def owned_per_view(model: Any, cameras: Sequence[Camera], others: Sequence[Camera], up: Sequence[float]) -> float:
    """The Gaussians of a count's model that ownership keeps against the scene's other training
    cameras (a part holding their footprints), per camera of the count.

    A fusion's step renders one view, whose cost is bounded once a part is wider than a view's
    footprint (the per-view price, :func:`radiant.runtime.profile_pricing._aggregate`), and also pays
    for every Gaussian of its model; a fused model holds about the *owned* Gaussians of its views,
    since where two parts' cameras see the same ground only one part's are kept
    (:mod:`radiant.aggregate.ownership`)."""
    import torch

    from radiant.aggregate.ownership import ownership
    from radiant.aggregate.retrain import AggregationPart

    if not len(model) or not cameras:
        return 0.0
    if not others:
        return float(len(model)) / len(cameras)
    rest = AggregationPart("rest", model.select(torch.arange(1)), tuple(others))  # it covers; its Gaussian is moot
    own = ownership([AggregationPart("count", model, tuple(cameras)), rest], np.asarray(up, dtype=np.float64))
    return float(own.keep[0].sum()) / len(cameras)


def step_per_unseen_gaussian(model: Any, cameras: Sequence[Camera], up: Sequence[float], config: AggregateConfig,
                             rounds: int = 3) -> float:
    """Seconds per retraining step for each Gaussian of a fused model that the step's view does not
    see: a fused model is a part like ``model`` in view and other parts beside it.

    Timed as ``model`` alone against ``model`` with a copy of itself moved beside it along the ground
    (perpendicular to where the cameras look, beyond any of their footprints), alternately
    ``rounds`` times; the median of the differences per step and per added Gaussian (one difference
    of two half-second timings ranged 0.008-0.245 us on one count: the host's noise is of the
    term's size; docs/plan.md, round eleven)."""
    from radiant.aggregate.retrain import AggregationPart, render_synthetic_views
    from radiant.gaussians import GaussianModel

    if not len(model) or not cameras:
        return 0.0
    padded = GaussianModel.concatenate([model, copies_beside(model, cameras, up)])
    # the copies are in no view, so both models' synthetic views are the model's: rendered once
    views = render_synthetic_views([AggregationPart("calibration", model, tuple(cameras))], config.background,
                                   config.backend)
    steps = max(config.epochs * len(cameras), 1)
    diffs = []
    for _ in range(max(rounds, 1)):
        t = [retrain_seconds([AggregationPart("calibration", m, tuple(cameras))], config, views) / steps
             for m in (model, padded)]
        diffs.append((t[1] - t[0]) / len(model))
    return max(0.0, float(np.median(diffs)))


def copies_beside(model: Any, cameras: Sequence[Camera], up: Sequence[float]) -> Any:
    """``model`` moved along the ground perpendicular to where ``cameras`` look, beyond every
    camera's footprint: the same Gaussians, which none of those views sees."""
    import torch

    from radiant.data.ground import normalize_up
    from radiant.gaussians import GaussianModel

    u = normalize_up(np.asarray(up, dtype=np.float64))
    centres = np.stack([c.center for c in cameras])
    forward = np.mean([np.asarray(c.viewmat, dtype=np.float64)[2, :3] for c in cameras], axis=0)  # camera z, world
    side = np.cross(u, forward)
    if float(np.linalg.norm(side)) < 1e-6:  # looking straight down: any direction on the ground
        side = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    side = side / float(np.linalg.norm(side))
    means = model.means.detach().cpu().numpy().astype(np.float64)
    height = float(max(np.max(centres @ u) - np.median(means @ u), 1.0))
    spread = float(np.ptp(np.concatenate([centres, means]) @ side)) + 1.0
    shift = torch.as_tensor((side * (2.0 * spread + 4.0 * height))[None], dtype=model.means.dtype)
    return GaussianModel(model.means + shift, model.scales, model.quats, model.opacities, model.sh0, model.shN)


def timed_aggregation(parts: Sequence[Any], config: AggregateConfig, epochs: int,
                       views: SyntheticViews | None = None) -> float:
    """CPU seconds per thread (capped at the wall time) of ``epochs`` epochs of the aggregation
    ``config`` runs on ``parts``, ``config.epochs`` of them timed and the rest continued (``views``:
    their synthetic views rendered already, counted at the seconds their rendering took). The owned
    aggregation's steps are :func:`radiant.aggregate.refine.refine`'s (every epoch timed: no stopping
    rule) and its compaction; the paper's, :func:`~radiant.aggregate.retrain.aggregate_models`'."""
    fixed_s, retrain_s, share = aggregation_times(parts, config, views, compaction=True)
    # the views are rendered once; every epoch retrains the same model on them
    return (fixed_s + retrain_s * epochs / max(config.epochs, 1)) * share


def retrain_seconds(parts: Sequence[Any], config: AggregateConfig, views: SyntheticViews) -> float:
    """CPU seconds per thread of the ``config.epochs`` retraining epochs alone (no rendering, no
    compaction: what a step costs)."""
    _fixed_s, retrain_s, share = aggregation_times(parts, config, views, compaction=False)
    return retrain_s * share


def aggregation_times(parts: Sequence[Any], config: AggregateConfig, views: SyntheticViews | None,
                       compaction: bool) -> tuple[float, float, float]:
    """(rendering + compaction, retraining) wall seconds of the aggregation ``config`` runs on
    ``parts``, and the share of the wall time its CPU per thread was (at most 1)."""
    from radiant.aggregate.retrain import aggregate_models

    c0, w0 = time.process_time(), time.perf_counter()
    if config.paper:
        agg = aggregate_models(parts, config, views=views)
        fixed_s, retrain_s = agg.render_s, agg.retrain_s
    else:
        fixed_s, retrain_s = timed_refine(parts, config, views, compaction)
    wall = time.perf_counter() - w0
    cpu = (time.process_time() - c0) / max(compute_threads(config.num_threads), 1)
    return fixed_s, retrain_s, min(1.0, cpu / wall) if wall > 0 and cpu > 0 else 1.0


def timed_refine(parts: Sequence[Any], config: AggregateConfig, views: SyntheticViews | None,
                  compaction: bool) -> tuple[float, float]:
    """(rendering + compaction, retraining) wall seconds of the owned aggregation's steps on the
    concatenation of ``parts``, every Gaussian trainable, on all their cameras' synthetic views."""
    import torch

    from radiant.aggregate.compact import compact
    from radiant.aggregate.refine import refine
    from radiant.aggregate.retrain import render_synthetic_views
    from radiant.gaussians import GaussianModel
    from radiant.train import scene_extent_of

    model = GaussianModel.concatenate([p.model for p in parts])
    cams = [c for p in parts for c in p.cameras]
    if views is None:
        views = render_synthetic_views(parts, config.background, config.backend)
    ref = refine(model, views.train_views(), torch.ones(len(model), dtype=torch.bool), replace(config, stop_rel=0.0),
                 scene_extent=scene_extent_of(cams))
    t0 = time.perf_counter()
    if compaction:
        compact(ref.model, cams, config.compact_tol, config.backend)
    return views.seconds + time.perf_counter() - t0, ref.seconds
