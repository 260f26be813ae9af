"""Region geometry for ARP: scene bounds, Voronoi regions, camera lookup and assignment.

Regions are shapely polygons (possibly multi-part) that tile the scene bounds: their
union is the bounds and their interiors are disjoint (Eqns. 10-11). Every overlay runs on
one fixed precision grid (``grid_size``) so that shared boundaries are bit-identical and
the tiling stays exact under repeated moves (:mod:`radiant.plan.tiling` moves them).

Cameras are assigned by point-in-polygon (closed polygons, ``shapely.intersects_xy``);
a camera on a shared boundary belongs to the lowest-index region at the start and keeps
its region for as long as that region still covers it (deterministic tie-break).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import MultiPoint, Point, Polygon
from shapely.geometry.base import BaseGeometry

from radiant.plan.neighbours import nearest_sites

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Margin added around the cameras' (and edges') bounding box, as a fraction of its extent.
BOUNDS_MARGIN = 0.02


def scene_bounds(camera_xy: FloatArray, edge_xy: FloatArray | None = None,
                 margin: float = BOUNDS_MARGIN) -> tuple[float, float, float, float]:
    """(minx, miny, maxx, maxy): bounding box of cameras and edges plus a relative margin."""
    pts = camera_xy if edge_xy is None else np.concatenate([camera_xy, edge_xy], axis=0)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    pad = max(margin * extent, 1e-6 * max(1.0, float(np.abs(pts).max())))
    return (float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad))


def grid_size_for(bounds: tuple[float, float, float, float], step: float | None = None) -> float:
    """The overlay precision grid: a power of two about 1e-9 of the scene extent.

    Snap-rounding noding is only consistent between overlays up to the grid, so a coarse
    grid would open gaps and overlaps of order ``grid x boundary length``; at 1e-9 of the
    extent these stay far below any camera spacing. (``step`` is accepted for callers that
    pass ARP's step; the grid never exceeds step/1024.)
    """
    extent = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    target = extent * 1e-9 if step is None else min(step / 1024.0, extent * 1e-9)
    return float(2.0 ** math.floor(math.log2(target)))


def voronoi_regions(edge_xy: FloatArray, bounds_poly: Polygon, grid: float) -> list[BaseGeometry]:
    """Voronoi cells of the edge positions (M, 2) clipped to the bounds, in edge order."""
    m = edge_xy.shape[0]
    if m == 1:
        return [shapely.set_precision(bounds_poly, grid)]
    cells = shapely.voronoi_polygons(MultiPoint([tuple(p) for p in edge_xy]), extend_to=bounds_poly)
    parts = list(shapely.get_parts(cells))
    regions: list[BaseGeometry | None] = [None] * m
    for cell in parts:
        inside = [i for i in range(m) if cell.covers(Point(edge_xy[i]))]
        assert len(inside) == 1, "each Voronoi cell holds exactly one edge position"
        regions[inside[0]] = cell
    out: list[BaseGeometry] = []
    covered: BaseGeometry = Polygon()
    for i, cell in enumerate(regions):
        assert cell is not None, f"no Voronoi cell for edge {i}"
        clipped = polygonal(shapely.intersection(cell, bounds_poly, grid_size=grid))
        clipped = polygonal(shapely.difference(clipped, covered, grid_size=grid))  # snap-induced overlaps
        covered = polygonal(shapely.union(covered, clipped, grid_size=grid))
        out.append(clipped)
    gap = polygonal(shapely.difference(bounds_poly, covered, grid_size=grid))
    if not gap.is_empty:  # slivers left by snapping go to the nearest region
        for piece in shapely.get_parts(gap):
            j = int(np.argmin([shapely.distance(piece.centroid, r) for r in out]))
            out[j] = polygonal(shapely.union(out[j], piece, grid_size=grid))
    return out


class CameraGrid:
    """Uniform-grid bucket index of camera positions for "which cameras lie near G?"."""

    def __init__(self, xy: FloatArray, bounds: tuple[float, float, float, float], per_cell: int = 64) -> None:
        n = xy.shape[0]
        minx, miny, maxx, maxy = bounds
        w, h = maxx - minx, maxy - miny
        cells = max(1, n // per_cell)
        side = math.sqrt(w * h / cells)
        self.nx = max(1, int(math.ceil(w / side)))
        self.ny = max(1, int(math.ceil(h / side)))
        self.cx, self.cy = w / self.nx, h / self.ny
        ix = np.clip(((xy[:, 0] - minx) / self.cx).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(((xy[:, 1] - miny) / self.cy).astype(np.int64), 0, self.ny - 1)
        cell = iy * self.nx + ix
        self.order = np.argsort(cell, kind="stable").astype(np.int64)
        self.offsets = np.searchsorted(cell[self.order], np.arange(self.nx * self.ny + 1)).astype(np.int64)
        xs = minx + np.arange(self.nx) * self.cx
        ys = miny + np.arange(self.ny) * self.cy
        gx, gy = np.meshgrid(xs, ys)  # row-major: cell id = iy * nx + ix
        # boxes slightly enlarged so that cameras on a cell border are never missed
        eps = 1e-9 * max(w, h)
        self.boxes = shapely.box(gx.ravel() - eps, gy.ravel() - eps, gx.ravel() + self.cx + eps,
                                 gy.ravel() + self.cy + eps)
        self.tree = shapely.STRtree(self.boxes)

    def query(self, geom: BaseGeometry) -> IntArray:
        """Indices of the cameras in the grid cells that intersect ``geom``."""
        if geom.is_empty:
            return np.zeros(0, dtype=np.int64)
        cells = self.tree.query(geom, predicate="intersects")
        if cells.size == 0:
            return np.zeros(0, dtype=np.int64)
        starts, stops = self.offsets[cells], self.offsets[cells + 1]
        lengths = stops - starts
        total = int(lengths.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64)
        # concatenation of the ranges order[starts[i]:stops[i]] without a Python loop
        shift = np.repeat(starts - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
        return self.order[np.arange(total, dtype=np.int64) + shift]


def covers_xy(geom: BaseGeometry, xy: FloatArray) -> npt.NDArray[np.bool_]:
    if geom.is_empty or xy.shape[0] == 0:
        return np.zeros(xy.shape[0], dtype=bool)
    return np.asarray(shapely.intersects_xy(geom, xy[:, 0], xy[:, 1]), dtype=bool)


def assign_cameras(regions: Sequence[BaseGeometry], xy: FloatArray) -> IntArray:
    """Region index of every camera (N,): the lowest-index closed region that covers it.

    A camera covered by none (only possible through rounding at the bounds) goes to the
    nearest region.
    """
    labels = np.full(xy.shape[0], -1, dtype=np.int64)
    for i, r in enumerate(regions):
        shapely.prepare(r)
        todo = np.flatnonzero(labels < 0)
        if todo.size == 0:
            break
        hit = covers_xy(r, xy[todo])
        labels[todo[hit]] = i
    assign_nearest(regions, xy, labels, range(len(regions)))
    return labels


def assign_voronoi(regions: Sequence[BaseGeometry], sites: FloatArray, xy: FloatArray,
                   bounds: tuple[float, float, float, float]) -> IntArray:
    """:func:`assign_cameras` for Voronoi regions of ``sites`` (M, 2), by nearest site.

    Equal to the polygon rule wherever the nearest site is clear; cameras within a
    rounding margin of a cell boundary fall back to the polygon rule itself.
    """
    dist, idx = nearest_sites(sites, xy)
    labels = idx[:, 0].astype(np.int64)
    extent = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    close = np.flatnonzero(dist[:, 1] - dist[:, 0] <= 1e-6 * extent)
    if close.size:
        labels[close] = assign_cameras(regions, xy[close])
    return labels


def assign_nearest(regions: Sequence[BaseGeometry], xy: FloatArray, labels: IntArray,
                    allowed: Sequence[int] | range) -> None:
    left = np.flatnonzero(labels < 0)
    if left.size == 0:
        return
    allowed = list(allowed)
    pts = shapely.points(xy[left])
    dist = np.stack([shapely.distance(pts, regions[j]) if not regions[j].is_empty
                     else np.full(left.size, np.inf) for j in allowed], axis=1)
    labels[left] = np.asarray(allowed, dtype=np.int64)[np.argmin(dist, axis=1)]


def polygonal(geom: BaseGeometry) -> BaseGeometry:
    """The polygonal part of an overlay result (drops degenerate lines and points)."""
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    polys = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and not p.is_empty]
    if not polys:
        return Polygon()
    return polys[0] if len(polys) == 1 else shapely.multipolygons(polys)


def polygon_rings(geom: BaseGeometry) -> list[list[list[list[float]]]]:
    """Every part of a (multi)polygon as a list of rings [[x, y], ...] (exterior first)."""
    out = []
    for part in shapely.get_parts(geom):
        if part.is_empty or part.geom_type != "Polygon":
            continue
        rings = [part.exterior] + list(part.interiors)
        out.append([[[float(x), float(y)] for x, y in list(r.coords)[:-1]] for r in rings])
    return out
