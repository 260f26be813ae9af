"""Ownership: where parts overlap, each piece of ground is represented by one part only (issue 17).

Concatenating separately trained parts doubles every Gaussian of the ground their cameras share
(the seams): two surfaces at the same place, each fitted to be opaque on its own. Before
retraining, each Gaussian is therefore *owned* once:

* a ground point ``x`` is **covered** by part ``q`` when it lies in ``q``'s coverage (the union of
  its cameras' ground footprints, :mod:`radiant.aggregate.coverage`);
* among the parts covering ``x``, the **owner** is the one with a camera footprint centre nearest
  ``x`` — the part with a camera looking most squarely at it, so its Gaussians there were fitted
  from the least oblique view;
* a Gaussian of part ``p`` at ``x`` is **kept** when no other part covers ``x`` (nothing else could
  stand for it, so it is never dropped) or when ``p`` owns ``x``; otherwise it is dropped.

So where parts overlap only the owner's Gaussians remain, and a Gaussian is dropped only where
another part's Gaussians represent that ground. ``merge-footprint`` (the fair merge baseline of
issue 13) is this rule alone; aggregation applies it before it retrains the overlap.

Alternatives measured (docs/hierarchy.md, issue 17): cutting by region polygon (``merge``)
ignores where cameras look, so a region's border strip is kept from a part that saw it only at
grazing angles (19.5 dB against 21.6 dB for this rule, without retraining); keeping duplicates and
letting retraining sort them out (the paper's aggregation) gave 0.28 dB more after 10 epochs but
kept 3.5x the Gaussians and took about 3x the fusion time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
import torch
from scipy.spatial import cKDTree
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.coverage import Coverage, GroundFrame, coverages
from radiant.aggregate.retrain import AggregationPart
from radiant.data.ground import to_ground
from radiant.gaussians import GaussianModel


@dataclass(frozen=True)
class Ownership:
    """Which Gaussians of each part are kept, and where parts overlap."""

    frame: GroundFrame
    coverages: list[Coverage]
    keep: list[np.ndarray]
    """Per part, bool [N_p]: the part's Gaussians that are kept."""
    overlap: BaseGeometry
    """Ground covered by two or more parts (where retraining needs views from both sides)."""

    @property
    def kept(self) -> int:
        return int(sum(k.sum() for k in self.keep))

    @property
    def dropped(self) -> int:
        return int(sum((~k).sum() for k in self.keep))


def ground_xy(model: GaussianModel, frame: GroundFrame) -> np.ndarray:
    """[N, 2] ground positions of ``model``'s Gaussian centres."""
    return to_ground(model.means.detach().cpu().numpy(), frame.up)


def owners(xy: np.ndarray, covs: Sequence[Coverage]) -> tuple[np.ndarray, np.ndarray]:
    """For ground points ``xy`` [N, 2]: ``covered`` [Q, N] (part q covers point n) and ``owner`` [N]
    (index of the covering part with the nearest footprint centre; -1 where no part covers)."""
    n = len(xy)
    covered = np.zeros((len(covs), n), dtype=bool)
    dist = np.full((len(covs), n), np.inf)
    for q, cov in enumerate(covs):
        if len(cov.centres) == 0 or n == 0:
            continue
        covered[q] = cov.covers(xy)
        if covered[q].any():
            dist[q, covered[q]] = cKDTree(cov.centres).query(xy[covered[q]])[0]
    owner = np.where(covered.any(0), np.argmin(dist, axis=0), -1) if len(covs) else np.full(n, -1)
    return covered, owner


def overlap_of(covs: Sequence[Coverage]) -> BaseGeometry:
    """Ground covered by at least two of ``covs``."""
    pieces = [a.union.intersection(b.union) for i, a in enumerate(covs) for b in covs[i + 1:]
              if not a.union.is_empty and not b.union.is_empty]
    pieces = [g for g in pieces if not g.is_empty]
    return shapely.union_all(pieces) if pieces else shapely.Polygon()


def ownership(parts: Sequence[AggregationPart], up: np.ndarray) -> Ownership:
    """Who keeps which Gaussians (see the module docstring)."""
    frame, covs = coverages(parts, up)
    keep = []
    for p, part in enumerate(parts):
        xy = ground_xy(part.model, frame)
        covered, owner = owners(xy, covs)
        others = np.delete(covered, p, axis=0).any(0) if len(covs) > 1 else np.zeros(len(xy), dtype=bool)
        keep.append(~others | (owner == p))
    return Ownership(frame, covs, keep, overlap_of(covs))


def owned_model(parts: Sequence[AggregationPart], own: Ownership) -> GaussianModel:
    """The concatenation of each part's kept Gaussians (parts in order)."""
    kept = [p.model.select(torch.as_tensor(k)) for p, k in zip(parts, own.keep, strict=True) if k.any()]
    if not kept:
        return GaussianModel.empty(max((p.model.sh_degree for p in parts), default=3))
    return GaussianModel.concatenate(kept)

