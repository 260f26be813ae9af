"""Nearest-neighbour queries of the planner, in numpy alone.

Equivalent to the ``scipy.spatial.cKDTree`` queries they replace (the same distances, exactly),
without importing ``scipy.spatial``: that import alone (it pulls in ``scipy.sparse`` and
``scipy.linalg``) took 0.55 s of a 100,000-camera ``radiant plan`` whose whole budget is 2 s.

* :func:`nearest_sites` — the nearest and second-nearest of a few sites (edges) for many points,
  by brute force in chunks (sites are edges: tens, not thousands).
* :func:`median_nn_distance` — the median distance from query points to their nearest other
  point of the set, on a uniform grid of buckets: a query's nearest point within one cell
  size is among the 3×3 cells around it; the cell doubles until that settles the median.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Points per chunk of the brute-force site query (chunk × sites distances in memory at once).
_CHUNK = 1 << 16
#: Mean candidates per query above which the grid's cell is shrunk before any distance is taken.
_CROWDED = 256.0
#: Candidate pairs per chunk of the grid query.
_PAIRS = 1 << 21


def nearest_sites(sites: FloatArray, xy: FloatArray) -> tuple[FloatArray, IntArray]:
    """``(dist, idx)`` of shape (N, 2): each point's nearest and second-nearest site
    (``cKDTree(sites).query(xy, k=2)``; with one site the second is ``inf`` / ``len(sites)``)."""
    s = np.asarray(sites, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n, m = p.shape[0], s.shape[0]
    dist = np.full((n, 2), np.inf)
    idx = np.full((n, 2), m, dtype=np.int64)
    if m == 0:
        return dist, idx
    k = min(2, m)
    for a in range(0, n, _CHUNK):
        q = p[a:a + _CHUNK]
        d2 = (q[:, None, 0] - s[None, :, 0]) ** 2 + (q[:, None, 1] - s[None, :, 1]) ** 2
        # a stable sort on (distance, index) breaks ties by the lower index, as cKDTree does
        order = np.argsort(d2, axis=1, kind="stable")[:, :k]
        idx[a:a + q.shape[0], :k] = order
        dist[a:a + q.shape[0], :k] = np.sqrt(np.take_along_axis(d2, order, axis=1))
    return dist, idx


def _nn_within_cell(xy: FloatArray, queries: IntArray, cell: float, max_mean: float = math.inf) -> FloatArray | None:
    """For each query index, the distance to its nearest other point when that is at most
    ``cell`` (exact then), else a value above ``cell`` (inf when the 3×3 cells hold nothing).
    None, without computing any distance, when the queries average more than ``max_mean``
    candidates (the cell is far too large for these points)."""
    lo = xy.min(axis=0)
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    ny = int(ij[:, 1].max()) + 3  # a margin row on each side: neighbour keys never wrap
    key = (ij[:, 0] + 1) * ny + (ij[:, 1] + 1)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    out = np.full(queries.size, np.inf)
    offsets = np.array([dx * ny + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)
    cells = key[queries][:, None] + offsets[None, :]  # (Q, 9)
    start = np.searchsorted(sorted_key, cells, side="left")
    count = np.searchsorted(sorted_key, cells, side="right") - start
    per_query = count.sum(axis=1)
    if per_query.mean() > max_mean:
        return None
    a = 0
    while a < queries.size:  # chunks of about _PAIRS candidate pairs
        cum = np.cumsum(per_query[a:])
        b = a + max(int(np.searchsorted(cum, _PAIRS, side="right")), 1)
        c, st = count[a:b].ravel(), start[a:b].ravel()
        total = int(c.sum())
        if total:
            pq = per_query[a:b]
            # candidate j of run r is sorted index st[r] + (j - first index of run r)
            run_first = np.repeat(np.cumsum(c) - c, c)
            cand = order[np.repeat(st, c) + (np.arange(total) - run_first)]
            q = np.repeat(queries[a:b], pq)
            dx, dy = xy[cand, 0] - xy[q, 0], xy[cand, 1] - xy[q, 1]
            d = np.sqrt(dx * dx + dy * dy)
            d[cand == q] = np.inf
            has = pq > 0  # the candidates of a query are contiguous: reduce each run
            first = (np.cumsum(pq) - pq)[has]
            out[a:b][has] = np.minimum.reduceat(d, first)
        a = b
    return out


def median_nn_distance(xy: FloatArray, queries: IntArray) -> float:
    """``median(cKDTree(xy).query(xy[queries], k=2)[0][:, 1])`` over the queries whose nearest
    other point is at a positive distance; NaN when there is none."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(queries, dtype=np.int64)
    if pts.shape[0] < 2 or q.size == 0:
        return math.nan
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if extent == 0.0:
        return math.nan  # every point at one place
    area = float(max((hi[0] - lo[0]) * (hi[1] - lo[1]), extent * extent / pts.shape[0]))
    cell = math.sqrt(area / pts.shape[0])  # about one point a cell, were they uniform
    may_shrink = True
    while True:
        # clustered points crowd a cell sized for uniform ones: shrink it first, then only grow
        found = _nn_within_cell(pts, q, cell, _CROWDED if may_shrink else math.inf)
        if found is None:
            cell /= 4.0
            continue
        may_shrink = False
        d = found
        # duplicates (distance 0) are left out of the median, as the caller's cKDTree code did
        d = d[d > 0]
        if d.size == 0:
            return math.nan
        settled = np.sort(d)
        mid = (settled.size - 1) // 2, settled.size // 2
        # exact as soon as both middle values are resolved: any unresolved one exceeds `cell`,
        # every resolved one does not
        if settled[mid[1]] <= cell or cell > 2.0 * extent:
            return float(0.5 * (settled[mid[0]] + settled[mid[1]]))  # np.median would import numpy.ma
        cell *= 2.0
