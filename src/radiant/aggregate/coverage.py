"""Where a fusion part looks: the ground footprints of its cameras (issue 17).

A part (a device model at an edge, an edge model at the cloud) comes with the cameras it was
trained for. Its **coverage** is the union of those cameras' ground footprints
(:func:`radiant.aggregate.regions.view_footprint`) and the footprints' centres. It is
region-level information: an edge model's coverage is the union over all the edge's cameras,
which the cloud already receives without device labels, so using it at the cloud learns no
device assignment. No image is read.

The plane footprints are cut with is estimated from the parts themselves, because the cloud has
neither images nor the scene's sparse points: the median height of all Gaussian centres along
``up`` (a ground-dominated aerial model puts most of its Gaussians on the ground). Corner rays
above the horizon are cut at 4x the highest camera's height above that plane, as the
evaluator's boundary views are (``runtime.evaluation``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.regions import inside_mask, view_footprint
from radiant.aggregate.retrain import AggregationPart
from radiant.data.ground import normalize_up, to_ground

#: Footprint corner rays are cut at this many times the highest camera's height above ground.
REACH_PER_HEIGHT = 4.0


@dataclass(frozen=True)
class GroundFrame:
    """The plane footprints are cut with and how far a grazing corner ray reaches."""

    up: np.ndarray
    height: float
    reach: float


@dataclass(frozen=True)
class Coverage:
    """One part's cameras on the ground."""

    name: str
    footprints: tuple[BaseGeometry, ...]
    """Each camera's ground footprint, in the part's camera order."""
    union: BaseGeometry
    centres: np.ndarray
    """[K, 2] footprint centres (where each camera looks on the ground)."""

    def covers(self, xy: np.ndarray) -> np.ndarray:
        """Bool [N]: ground points ``xy`` [N, 2] inside some footprint of this part."""
        return inside_mask(xy, self.union)


def ground_frame(parts: Sequence[AggregationPart], up: np.ndarray) -> GroundFrame:
    """The ground plane and corner-ray reach of ``parts`` (see the module docstring)."""
    u = normalize_up(up)
    heights = [p.model.means.detach().cpu().numpy().astype(np.float64) @ u for p in parts if len(p.model)]
    height = float(np.median(np.concatenate(heights))) if heights else 0.0
    cams = [c for p in parts for c in p.cameras]
    top = max((float(c.center @ u) - height for c in cams), default=1.0)
    return GroundFrame(u, height, REACH_PER_HEIGHT * max(top, 1.0))


def coverage_of(part: AggregationPart, frame: GroundFrame) -> Coverage:
    """The footprints of ``part``'s cameras on ``frame``'s plane."""
    fps = tuple(view_footprint(c, frame.up, frame.height, frame.reach) for c in part.cameras)
    if not fps:
        return Coverage(part.name, (), shapely.Polygon(), np.zeros((0, 2)))
    centres = np.array([[fp.centroid.x, fp.centroid.y] if fp.area > 0 else to_ground(c.center[None], frame.up)[0]
                        for fp, c in zip(fps, part.cameras, strict=True)], dtype=np.float64)
    return Coverage(part.name, fps, shapely.union_all(fps), centres)


def coverages(parts: Sequence[AggregationPart], up: np.ndarray) -> tuple[GroundFrame, list[Coverage]]:
    """The ground frame of ``parts`` and each part's coverage (parts with an empty model cover nothing:
    a failed device must not claim ground it has no Gaussians for)."""
    frame = ground_frame(parts, up)
    out = [coverage_of(p, frame) if len(p.model) else Coverage(p.name, (), shapely.Polygon(), np.zeros((0, 2)))
           for p in parts]
    return frame, out
