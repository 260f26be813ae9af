"""Seam-limited fusion: add new edge models to a finished global model, retraining only near the seam.

When a survey grows (issue 14), the old global model ``G_old`` covers the old regions and the new
edges bring models of the new regions. Only Gaussians that views on both sides can see need to
change. With the new regions' union ``U_new`` and a margin ``m``:

* the **seam zone** is ``Z = U_new ⊕ m`` (the new regions grown by ``m`` on the ground plane);
* the old Gaussians whose ground position is in ``Z`` are fused with the new models by the
  aggregation ``config`` gives: the owned aggregation (issue 17,
  :func:`~radiant.aggregate.owned.fuse_owned`: ownership unless ``config.ownership`` is
  ``"none"``, retraining, compaction) or, with ``AggregateConfig.paper_defaults()``, the paper's
  plain concatenation and retraining (:func:`~radiant.aggregate.retrain.aggregate_models`).
  ``radiant extend`` retrains the plain concatenation on every seam view and then compacts it
  (``ownership="none"``, ``retrain="all"``: docs/hierarchy.md, sessions 20 and 21). The old
  part's views are the old model's seam Gaussians rendered alone at the old cameras whose
  footprint meets ``Z``, each new model's are its own renderings at its cameras; no image is read;
* every other old Gaussian is kept as it is, bit for bit, and concatenated back first;
* a new model's Gaussians whose ground position lies outside ``Z`` are dropped: no new view shows
  that ground (its footprints end within ``Z``), so they are floaters of the new devices' training,
  which no retraining view would correct and which would cover old views (at the default size they
  cost the old area 5.8 dB).

The margin (:func:`seam_margin`) is how far the new cameras' ground footprints reach past the
new regions into the old area: any old Gaussian a new view can show on the ground lies within it,
so everything the new views' targets constrain is trainable, and nothing beyond it can be
disturbed by the retraining.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
import torch
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.merge import region_mask
from radiant.aggregate.owned import fuse_owned
from radiant.aggregate.regions import view_footprint
from radiant.aggregate.retrain import AggregateConfig, AggregationPart, aggregate_models
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel


def seam_margin(new_cameras: Sequence[Camera], new_union: BaseGeometry, up: np.ndarray, height: float,
                max_distance: float) -> float:
    """The farthest any new camera's ground footprint (at ``height``) reaches outside ``new_union``."""
    reach = 0.0
    for cam in new_cameras:
        fp = view_footprint(cam, up, height, max_distance)
        outside = fp.difference(new_union)
        if outside.is_empty:
            continue
        coords = np.concatenate([np.asarray(g.exterior.coords) for g in shapely.get_parts(outside)
                                 if g.geom_type == "Polygon"] or [np.zeros((0, 2))])
        if len(coords):
            reach = max(reach, float(shapely.distance(new_union, shapely.points(coords)).max()))
    return reach


@dataclass
class SeamFusion:
    """The fused global model and what the seam retraining did."""

    model: GaussianModel
    kept: int  # old Gaussians outside the zone, first in ``model``, bit-identical
    retrained_old: int  # old Gaussians inside the zone
    new_in: int  # Gaussians of the new models
    pruned: int
    old_views: int  # old cameras whose synthetic views were used
    new_views: int
    render_s: float
    retrain_s: float
    dropped_new: int = 0  # Gaussians of the new models outside the zone (see the module docstring)
    details: dict = field(default_factory=dict)
    """The owned aggregation's report (ownership drops, views, epochs; empty for the paper's)."""


def fuse_at_seam(old_model: GaussianModel, old_cameras: Sequence[Camera], new_parts: Sequence[AggregationPart],
                 zone: BaseGeometry, up: np.ndarray, height: float, max_distance: float,
                 config: AggregateConfig) -> SeamFusion:
    """``G_old`` outside ``zone`` untouched, then the aggregation of its seam Gaussians with the new parts."""
    if not new_parts:
        raise ValueError("seam fusion: no new edge models")
    inside = torch.as_tensor(region_mask(old_model, zone, up))
    kept = old_model.select(~inside)
    seam_old = old_model.select(inside)
    seam_cams = tuple(c for c in old_cameras if view_footprint(c, up, height, max_distance).intersects(zone))
    cropped = [AggregationPart(p.name, p.model.select(torch.as_tensor(region_mask(p.model, zone, up))), p.cameras)
               for p in new_parts]
    parts = [AggregationPart("old-seam", seam_old, seam_cams), *cropped]
    details: dict = {}
    if config.paper:
        res = aggregate_models(parts, config)
        seam_model, removed, render_s, retrain_s = res.model, res.pruned, res.render_s, res.retrain_s
    else:
        own = fuse_owned(parts, config, np.asarray(up, dtype=np.float64))
        seam_model, removed, render_s, retrain_s = own.model, own.removed, own.render_s, own.retrain_s
        details = own.report()
    fused = GaussianModel.concatenate([kept, seam_model]) if len(kept) else seam_model
    n_new = sum(len(p.model) for p in new_parts)
    return SeamFusion(fused.detach(), len(kept), len(seam_old), n_new, removed, len(seam_cams),
                      sum(len(p.cameras) for p in new_parts), render_s, retrain_s,
                      dropped_new=n_new - sum(len(p.model) for p in cropped), details=details)
