"""The regions of ARP as a tiling whose borders move (the paper's Move_boundary).

A :class:`Tiling` holds regions that tile the scene bounds (:mod:`radiant.plan.geometry`) and every
camera's region. Moving region m's boundary by d along its normal:

* grow:   ``R_m' = (R_m ⊕ d) ∩ bounds`` and every other ``R_j' = R_j − R_m'``
  (⊕ d is the Minkowski buffer, mitred joins);
* shrink: the neighbours ``j`` (regions touching ``R_m``) each take, in index order,
  ``piece_j = R_m_left ∩ (R_j ⊕ d)`` — the part of m within d of j — so the shared
  boundaries move inward by d while the outer boundary stays on the bounds.

A region left in several parts keeps its largest; the others go to the region they share the
longest border with. :meth:`Tiling.crossing_distance` is the distance at which a given number of
cameras cross a region's border.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Point, box
from shapely.geometry.base import BaseGeometry

from radiant.plan.geometry import (
    CameraGrid,
    assign_cameras,
    assign_nearest,
    assign_voronoi,
    covers_xy,
    polygonal,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_MITRE = {"join_style": "mitre", "mitre_limit": 2.0}

#: :meth:`Tiling.crossing_distance` first looks within this fraction of its reach of the border ...
CROSSING_BANDS = 2.5
#: ... and samples the candidates when more than this many cameras must cross.
CROSSING_SAMPLE = 128


class Tiling:
    """Regions tiling the bounds, with the cameras' region labels kept up to date."""

    def __init__(self, regions: Sequence[BaseGeometry], xy: FloatArray,
                 bounds: tuple[float, float, float, float], grid: float,
                 voronoi_sites: FloatArray | None = None) -> None:
        self.regions: list[BaseGeometry] = list(regions)
        self.xy = xy
        self.bounds_poly = box(*bounds)
        self.grid = grid
        if voronoi_sites is not None and len(self.regions) > 1:
            self.labels = assign_voronoi(self.regions, voronoi_sites, xy, bounds)
        else:
            self.labels = assign_cameras(self.regions, xy)
        self.counts = np.bincount(self.labels, minlength=len(self.regions)).astype(np.int64)
        self.index = CameraGrid(xy, bounds)

    def _neighbours(self, geom: BaseGeometry, skip: int) -> list[int]:
        if geom.is_empty:
            return []
        regions = np.array(self.regions, dtype=object)
        hits = shapely.intersects(shapely.envelope(regions), shapely.envelope(geom))
        hits[hits] = shapely.intersects(regions[hits], geom)
        return [j for j in np.flatnonzero(hits).tolist() if j != skip and not self.regions[j].is_empty]

    def _receiving_neighbours(self, m: int, receivers: set[int] | None) -> list[int]:
        """The neighbours of region m that take what it sheds: those in ``receivers`` when any of
        them borders m, else every neighbour (:meth:`shrink`)."""
        neighbours = self._neighbours(self.regions[m], m)
        if receivers is not None and any(j in receivers for j in neighbours):
            return [j for j in neighbours if j in receivers]
        return neighbours

    def grow(self, m: int, d: float, seed_xy: tuple[float, float]) -> list[int]:
        """Expand region m by d (taking from its neighbours); returns the changed regions."""
        old = self.regions[m]
        if old.is_empty:  # a region emptied earlier restarts from a disc around its edge
            grown = Point(seed_xy).buffer(d, quad_segs=4)
        else:
            grown = shapely.buffer(old, d, **_MITRE)
        new_m = polygonal(shapely.intersection(grown, self.bounds_poly, grid_size=self.grid))
        new_m = polygonal(shapely.union(new_m, old, grid_size=self.grid))
        changed = {m: new_m}
        for j in self._neighbours(new_m, m):
            changed[j] = polygonal(shapely.difference(self.regions[j], new_m, grid_size=self.grid))
        strip = polygonal(shapely.difference(new_m, old, grid_size=self.grid))
        return self._apply(changed, strip, losers=set(changed) - {m})

    def crossing_distance(self, m: int, k: int, grow: bool, reach: float, margin: float,
                          receivers: set[int] | None = None) -> float | None:
        """How far region m's border must move for ``k`` cameras to cross it: grown
        (:meth:`grow`), the cameras of other regions nearest m; shrunk (:meth:`shrink`, the same
        ``receivers``), m's cameras nearest its neighbours. The k-th camera's distance plus half the
        gap to the next one, at most ``margin``; None when fewer than k cameras lie within ``reach``.
        Distances are to the outlines simplified by ``margin`` (snapping leaves them many vertices,
        and exact distances to them were most of a 100k-camera plan's time)."""
        region = self.regions[m]
        if k < 1 or region.is_empty:
            return None
        minx, miny, maxx, maxy = region.bounds
        window = (minx - 2 * reach, miny - 2 * reach, maxx + 2 * reach, maxy + 2 * reach)

        def outline(g: BaseGeometry) -> BaseGeometry:
            return shapely.simplify(shapely.clip_by_rect(g.boundary, *window), margin, preserve_topology=False)

        own = outline(region)
        if grow:
            target = own
        else:  # from inside m, a neighbour is as far as the part of m's outline they share
            neighbours = self._receiving_neighbours(m, receivers)
            if not neighbours:
                return None
            others = shapely.union_all([outline(self.regions[j]) for j in neighbours])
            target = shapely.intersection(own, shapely.buffer(others, margin, quad_segs=2))
            if target.is_empty:
                target = others
        # the cameras of the right side within a band along the border that moves (prepared
        # point-in-polygon, cheap), widened until it holds k of them, get exact distances
        width = min(reach, max(reach / CROSSING_BANDS, margin))
        # for many cameras, every s-th candidate and the (k/s)-th distance: the same distance to
        # within the spread of a sample of CROSSING_SAMPLE cameras, at 1/s of the cost
        stride = max(1, k // CROSSING_SAMPLE)
        k = -(-k // stride)
        while True:
            band = shapely.buffer(target, width + margin, quad_segs=2)
            near = self.index.query(band)[::stride]
            near = near[(self.labels[near] != m) if grow else (self.labels[near] == m)]
            shapely.prepare(band)
            cand = near[shapely.intersects_xy(band, self.xy[near, 0], self.xy[near, 1])]
            if cand.size:
                dist = shapely.distance(target, shapely.points(self.xy[cand]))
                dist = np.sort(dist[dist <= width])
            else:
                dist = np.zeros(0)
            if dist.size > k or width >= reach:
                break
            width = min(2.0 * width, reach)
        if dist.size < k:
            return None
        kth = float(dist[k - 1])
        gap = (float(dist[k]) if dist.size > k else width) - kth
        return kth + min(0.5 * gap, margin)

    def shrink(self, m: int, d: float, receivers: set[int] | None = None) -> list[int]:
        """Shrink region m by d, its neighbours taking the strip; returns the changed regions.

        With ``receivers``, only those of m's neighbours take a share (the strip along the
        others stays with m), unless none of them borders m: then every neighbour does."""
        old = self.regions[m]
        left = old
        changed: dict[int, BaseGeometry] = {}
        # only the parts of a neighbour within reach of m matter for its buffer: clip them to
        # m's envelope grown by 3d (more than the 2d a mitred corner can reach)
        minx, miny, maxx, maxy = old.bounds
        for j in self._receiving_neighbours(m, receivers):
            near = shapely.clip_by_rect(self.regions[j], minx - 3 * d, miny - 3 * d, maxx + 3 * d, maxy + 3 * d)
            reach = shapely.buffer(near, d, **_MITRE)
            piece = polygonal(shapely.intersection(left, reach, grid_size=self.grid))
            if piece.is_empty or piece.area == 0.0:
                continue
            changed[j] = polygonal(shapely.union(self.regions[j], piece, grid_size=self.grid))
            left = polygonal(shapely.difference(left, piece, grid_size=self.grid))
        if not changed:
            return []
        changed[m] = left
        strip = polygonal(shapely.difference(old, left, grid_size=self.grid))
        return self._apply(changed, strip, losers={m})

    def _defragment(self, changed: dict[int, BaseGeometry], losers: set[int]) -> list[BaseGeometry]:
        """Keep each changed region connected: its largest part stays, every other part
        goes to the region sharing the longest border with it. Returns the moved parts and adds
        the regions they left to ``losers``."""
        moved: list[BaseGeometry] = []
        for j in sorted(changed):
            g = changed[j]
            if g.geom_type != "MultiPolygon":
                continue
            parts = list(shapely.get_parts(g))
            main = int(np.argmax([p.area for p in parts]))
            changed[j] = parts[main]
            for i, frag in enumerate(parts):
                if i == main:
                    continue
                border = frag.boundary
                best, best_len = j, 0.0
                for k in range(len(self.regions)):
                    if k == j:
                        continue
                    rk = changed.get(k, self.regions[k])
                    if rk.is_empty or not shapely.intersects(rk, frag):
                        continue
                    length = shapely.intersection(border, rk).length
                    if length > best_len:
                        best, best_len = k, length
                if best == j:  # touches no other region along a line: leave it in place
                    changed[j] = polygonal(shapely.union(changed[j], frag, grid_size=self.grid))
                    continue
                rb = changed.get(best, self.regions[best])
                changed[best] = polygonal(shapely.union(rb, frag, grid_size=self.grid))
                moved.append(frag)
                losers.add(j)
        return moved

    def _apply(self, changed: dict[int, BaseGeometry], strip: BaseGeometry, losers: set[int]) -> list[int]:
        """Install the changed regions and relabel the cameras that left theirs.

        ``losers``: the changed regions that gave area away (a shrunk region, a grown one's
        neighbours); the others only gained, so their cameras stay, and only the cameras of
        the losers inside the strip are tested (half the candidates near a boundary)."""
        changed = {j: polygonal(g) for j, g in changed.items()}
        losers = set(losers)
        fragments = self._defragment(changed, losers)
        if fragments:
            strip = shapely.union_all([strip, *fragments])
        for j, g in changed.items():
            shapely.prepare(g)
            self.regions[j] = g
        keys = sorted(changed)
        # only cameras in the changed strip can change region (the regions differ nowhere else),
        # and of those only the losers' cameras: a loser's camera near the strip (in a grid cell
        # that meets it) that its new region no longer covers is one the strip took (cameras
        # on the closed polygons' outlines stay where a region still covers them)
        if strip.is_empty:
            return keys
        cand = self.index.query(strip)
        if cand.size == 0:
            return keys
        old_labels = self.labels[cand]
        in_changed = np.isin(old_labels, sorted(losers))
        cand, old_labels = cand[in_changed], old_labels[in_changed]
        if cand.size == 0:
            return keys
        pts = self.xy[cand]
        keep = np.zeros(cand.size, dtype=bool)
        for j in sorted(losers):
            sel = old_labels == j
            if sel.any():
                keep[sel] = covers_xy(self.regions[j], pts[sel])
        moved = cand[~keep]
        if moved.size:
            new = np.full(moved.size, -1, dtype=np.int64)
            moved_xy = self.xy[moved]
            for j in keys:
                if self.regions[j].is_empty:
                    continue
                # only points inside the region's (closed) bounding box can be covered by it
                minx, miny, maxx, maxy = self.regions[j].bounds
                todo = np.flatnonzero((new < 0) & (moved_xy[:, 0] >= minx) & (moved_xy[:, 0] <= maxx)
                                      & (moved_xy[:, 1] >= miny) & (moved_xy[:, 1] <= maxy))
                if todo.size:
                    hit = covers_xy(self.regions[j], moved_xy[todo])
                    new[todo[hit]] = j
                if not (new < 0).any():
                    break
            if (new < 0).any():
                sub = new.copy()
                assign_nearest(self.regions, self.xy[moved], sub, keys)
                new = sub
            np.subtract.at(self.counts, self.labels[moved], 1)
            np.add.at(self.counts, new, 1)
            self.labels[moved] = new
        return keys
