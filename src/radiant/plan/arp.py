"""Adaptive Region Planning (paper §III-B, Algorithm 1) on the cloud side.

The cloud knows the edge positions and the camera positions; it asks each edge only for
its predicted completion time for a number of cameras (:class:`EdgeOracle`), never for
device allocations. Starting from the Voronoi regions of the edges clipped to the scene
bounds, while ``max_m |T^m − T̄| > threshold · T̄`` it moves the boundary of the most
deviating region ``m* = argmax_m |T^m − T̄|`` (Eqn. 12) by ``d`` along its normal —
shrinking it when slow, growing it when fast — and re-estimates the changed regions.

Step ``d``: given, it is the paper's constant step; automatic (``step=None``), it is how far
m*'s boundary must move for m* to meet T̄ — the count k* meeting T̄ found by asking the edge
for its time at trial counts, turned into a distance by the region's camera density and
perimeter, or, where that density is not trusted, by where that many cameras cross the border —
clipped to [s/256, 32 s] with s the median nearest-neighbour camera spacing.
Either way each region's step is halved whenever its move flips direction (it oscillates
around its balance point) and doubled back (up to the full step) when it repeats.

The loop stops at the threshold or the iteration cap and returns the best plan seen: a plan
meeting the threshold before one that does not, then the smallest slowest-edge time
``max_m T^m`` (Eqn. 9); never one slower than the Voronoi start.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from shapely.geometry import box
from shapely.geometry.base import BaseGeometry

from radiant.plan.edge import EdgeOracle
from radiant.plan.geometry import grid_size_for, scene_bounds, voronoi_regions
from radiant.plan.neighbours import median_nn_distance
from radiant.plan.tiling import Tiling

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Steps are never halved below this fraction of the initial step.
MIN_STEP_FRACTION = 1.0 / 256
#: The automatic step is at most this many camera spacings.
MAX_STEP_FACTOR = 32.0
#: The automatic step looks for the cameras that must cross a border within this many times the
#: density step (at least a camera spacing) of it.
CROSSING_REACH = 4.0
#: ... and moves the border at most this many camera spacings past the last of them.
CROSSING_MARGIN = 0.25


class InfeasibleSystemError(ValueError):
    """The whole system cannot hold the scene's cameras (sum of the memory caps too small)."""


def imbalance(times: FloatArray) -> float:
    """``max_m |T^m − T̄| / T̄`` (Fig. 13); inf while an edge is infeasible, 0 if all idle."""
    if not np.all(np.isfinite(times)):
        return math.inf
    mean = float(times.mean())
    if mean <= 0.0:
        return 0.0
    return float(np.max(np.abs(times - mean)) / mean)


def idle_edges(times: FloatArray, counts: IntArray, first_camera: FloatArray) -> npt.NDArray[np.bool_]:
    """Edges that are best left without cameras: none now, and one camera would already take them
    past the slowest edge (``first_camera[m] = T^m(1)``), so giving them any only lengthens the plan."""
    if not np.all(np.isfinite(times)):
        return np.zeros(times.shape, dtype=bool)
    return (counts == 0) & (first_camera > times.max())


def working_imbalance(times: FloatArray, idle: npt.NDArray[np.bool_]) -> float:
    """:func:`imbalance` over the edges that are not idle (:func:`idle_edges`)."""
    return imbalance(times[~idle]) if (~idle).any() else imbalance(times)


def camera_spacing(xy: FloatArray, seed: int = 0, sample: int = 20000) -> float:
    """Median nearest-neighbour distance of the cameras (a random subset of queries)."""
    n = xy.shape[0]
    if n < 2:
        return 1.0
    rng = np.random.default_rng(seed)
    q = np.arange(n) if n <= sample else rng.choice(n, size=sample, replace=False)
    nn = median_nn_distance(xy, q)
    if math.isfinite(nn):
        return nn
    lo, hi = xy.min(axis=0), xy.max(axis=0)  # every camera duplicated: fall back to the area
    return float(max(math.sqrt(max(float(np.prod(hi - lo)), 1e-12) / n), 1e-9))


@dataclass
class ArpResult:
    regions: list[BaseGeometry]  # one (multi)polygon per edge, tiling `bounds`
    labels: IntArray  # (N,) region index of every camera
    times: FloatArray  # (M,) predicted T^m of the returned plan
    imbalance: list[float]  # one value per iteration; [0] is the Voronoi start
    bounds: tuple[float, float, float, float]
    step: float  # the initial d
    iterations: int  # boundary moves made
    best_iteration: int  # iteration whose plan is returned
    converged: bool  # the threshold was reached
    start_times: FloatArray = field(default_factory=lambda: np.zeros(0))  # (M,) T^m of the Voronoi start


def check_feasible(oracles: Sequence[EdgeOracle], n: int) -> None:
    """InfeasibleSystemError unless the edges' devices can hold ``n`` cameras in all."""
    _check_total_capacity(sum(o.capacity() for o in oracles), n)


def _check_total_capacity(total: float, n: int) -> None:
    if total < n:
        raise InfeasibleSystemError(
            f"the system cannot hold the scene: its devices can take {total:g} cameras in all "
            f"(memory caps, max_images/max_gaussians), the scene has {n}")


def voronoi_plan(camera_xy: FloatArray, edge_xy: FloatArray,
                 bounds: tuple[float, float, float, float] | None = None, step: float | None = None) -> Tiling:
    """The unbalanced start (and the Even baseline's regions); ``step`` coarsens the grid."""
    b = scene_bounds(camera_xy, edge_xy) if bounds is None else bounds
    grid = grid_size_for(b, step)
    # bounds on the precision grid, so that snapping never moves the outer boundary
    b = (math.floor(b[0] / grid) * grid, math.floor(b[1] / grid) * grid,
         math.ceil(b[2] / grid) * grid, math.ceil(b[3] / grid) * grid)
    regions = voronoi_regions(edge_xy, box(*b), grid)
    return Tiling(regions, camera_xy, b, grid, voronoi_sites=edge_xy)


def _target_count(oracle: EdgeOracle, t_ref: float, k_now: int, hi: int) -> int:
    """Largest k in [0, hi] with ``T(k) <= t_ref`` (T is non-decreasing in k).

    Exponential search upwards from the current count, then bisection, so that an edge is
    never asked about counts far beyond what it could take.
    """
    lo, up = 0, min(k_now, hi)  # T(0) = 0 <= t_ref
    if oracle.completion_time(up) <= t_ref:
        lo = up
        up = max(2 * lo, lo + 1)
        while up < hi and oracle.completion_time(up) <= t_ref:
            lo, up = up, 2 * up
        if up >= hi:
            up = hi
            if oracle.completion_time(hi) <= t_ref:
                return hi
    # invariant: T(lo) <= t_ref < T(up)
    while up - lo > 1:
        mid = (lo + up) // 2
        if oracle.completion_time(mid) <= t_ref:
            lo = mid
        else:
            up = mid
    return lo


@dataclass(frozen=True)
class AutoStep:
    """One automatic step (:func:`_newton_step`)."""

    distance: float
    cameras: int
    """The count change it aims at, ``|k* - k_m|`` (at least one)."""
    by_density: bool
    """Whether the distance came from the region's mean camera density (else from the cameras
    that must cross, :meth:`Tiling.crossing_distance`)."""
    density_agrees: bool
    """Whether the density step was within a factor 2 of the crossing one (when both were formed)."""


#: A density step within this factor of the crossing one (or moving within it of the cameras aimed
#: at) is trusted for the region's next moves ...
DENSITY_TRUST = 2.0
#: ... while it is at most this many camera spacings (a longer one is checked against the cameras
#: that cross each time: a region's density changes as it grows, and one trusted long step took
#: every camera of three regions).
TRUSTED_STEP_MAX = 4.0


def _newton_step(tiling: Tiling, oracle: EdgeOracle, m: int, t_ref: float, cap: float, n_total: int,
                 density_all: float, d0: float, direction: int = 0, receivers: set[int] | None = None,
                 trust_density: bool = True) -> AutoStep:
    """The automatic step: how far region m's boundary must move to reach ``T^m = t_ref``.

    The edge is asked for its completion time at trial counts to find the count ``k*``
    whose time meets the mean (the cloud still sees only times); the count change
    ``|k* - k_m|`` (at least one camera) is turned into a distance through the region's
    camera density and the length of the border that moves: ``d = |Δk| / (density · border)``,
    clipped to ``[d0 / 256, 32 d0]`` with ``d0`` the camera spacing. The border is the outline
    less its part on the scene's bounds (which neither a shrink nor a grow moves), at least a
    quarter of the outline (a region that touches others only at a corner would otherwise take
    an unbounded step); the whole outline made the steps of a region on the bounds 1.3-4x too
    short (100k cameras on 16 edges: 111 moves instead of 158).

    The density assumes the region's cameras spread evenly over it. Regions tile the scene's
    bounding box and a survey need not fill it: on a 21-camera courtyard (strecha-herzjesu-P25,
    System 1) the fast edge's region held three cameras in one corner of a large polygon, one grow of
    18 m took every camera of the other two regions, and they had no border left to take any back
    (imbalance 49 % after 101 moves). So where the density is not trusted (``trust_density``
    False), or its step is longer than ``TRUSTED_STEP_MAX`` camera spacings, and a ``direction`` is
    given (+1 grow, -1 shrink towards ``receivers``), the distance is the one at which that many
    cameras cross the border (:meth:`Tiling.crossing_distance`; the cloud knows the camera
    positions), looked for within a few density steps of it; the run keeps whether the density would
    have agreed. (Always taking the crossing distance cost the 100k-camera plan 1.5 s against 0.95 s.)
    """
    k_m = int(tiling.counts[m])
    hi = int(min(n_total, cap))
    k_star = _target_count(oracle, t_ref, k_m, hi) if math.isfinite(t_ref) else hi
    delta = max(abs(k_star - k_m), 1)
    region = tiling.regions[m]
    area = region.area
    density = k_m / area if k_m > 0 and area > 0 else density_all
    if region.is_empty:
        perimeter = 2 * math.pi * d0
    else:
        # only the border shared with other regions moves (the scene's bounds stay put)
        outer = region.boundary.intersection(tiling.bounds_poly.boundary).length
        perimeter = max(region.length - outer, 0.25 * region.length)

    def clip(d: float) -> float:
        return float(min(max(d, d0 * MIN_STEP_FRACTION), d0 * MAX_STEP_FACTOR))

    d = clip(delta / max(density * perimeter, 1e-300))
    if direction == 0 or (trust_density and d <= TRUSTED_STEP_MAX * d0):
        return AutoStep(d, delta, True, True)
    # looked for within a few density steps (and camera spacings) of the border: distances to a
    # many-vertex outline cost
    reach = min(d0 * MAX_STEP_FACTOR, CROSSING_REACH * max(d, d0))
    crossing = tiling.crossing_distance(m, delta, direction > 0, reach, CROSSING_MARGIN * d0, receivers)
    if crossing is None:
        # fewer cameras than wanted lie within reach (which is at least the density step): the
        # density step, left untrusted, so the region's next move checks again
        return AutoStep(d, delta, False, False)
    c = clip(crossing)
    return AutoStep(c, delta, False, c / DENSITY_TRUST <= d <= c * DENSITY_TRUST)


def _regrow_empty(tiling: Tiling, m: int, d: float, edge_xy: FloatArray) -> list[int]:
    """A region that must shrink but borders no other region (they were emptied, polygons and all):
    the emptied region whose edge is nearest m's restarts from a disc of radius d around its edge,
    taking its area from m (:meth:`Tiling.grow`). Returns the changed regions (none if no region is
    empty: then m covers nothing it can give)."""
    empty = [j for j, r in enumerate(tiling.regions) if j != m and r.is_empty]
    if not empty:
        return []
    j = min(empty, key=lambda i: float(np.linalg.norm(edge_xy[i] - edge_xy[m])))
    return tiling.grow(j, d, (float(edge_xy[j, 0]), float(edge_xy[j, 1])))


#: ARP stops when this many moves in a row found no better plan (below the threshold it is met
#: earlier): where the fastest plan leaves an edge without cameras (its devices would only lengthen
#: the critical path) the imbalance of the regions can never reach the threshold, and the demo
#: spent 16 s on 500 moves whose best plan came early.
PATIENCE = 100


def run_arp(camera_xy: FloatArray, edge_xy: FloatArray, oracles: Sequence[EdgeOracle], *,
        threshold: float = 0.05, max_iterations: int = 500, step: float | None = None,
        seed: int = 0, patience: int = PATIENCE) -> ArpResult:
    """Algorithm 1. camera_xy (N, 2), edge_xy (M, 2), one oracle per edge in the same order.

    Stops at the threshold, after ``max_iterations`` moves, or after ``patience`` moves in a row
    without a better plan than the best one so far."""
    xy = np.ascontiguousarray(camera_xy, dtype=np.float64)
    exy = np.ascontiguousarray(edge_xy, dtype=np.float64)
    m_count = exy.shape[0]
    assert len(oracles) == m_count
    # each edge's capacity asked once (at run time a question is a message to the edge)
    caps = np.array([o.capacity() for o in oracles], dtype=np.float64)
    _check_total_capacity(float(caps.sum()), xy.shape[0])
    d0 = camera_spacing(xy, seed) if step is None else float(step)
    if not (d0 > 0 and math.isfinite(d0)):
        raise ValueError(f"ARP step d must be a positive number (got {d0})")
    tiling = voronoi_plan(xy, exy, step=d0)
    times = np.array([o.completion_time(int(c)) for o, c in zip(oracles, tiling.counts, strict=True)])
    start_times = times.copy()
    # an edge whose first camera would make it the slowest is left idle once empty: the mean, the
    # worst region and the imbalance are then taken over the others (without this the empty edge,
    # 100 % below the mean, was chosen to grow at every move and the others never balanced)
    first_camera = np.array([o.completion_time(1) for o in oracles], dtype=np.float64)
    idle = idle_edges(times, tiling.counts, first_camera)
    history = [working_imbalance(times, idle)]

    def rank(imb: float) -> tuple[int, float, float, float]:
        # plans rank by (misses the threshold, cameras over the edges' caps, slowest edge,
        # imbalance): a balanced plan wins, then the fastest one; while every plan overflows a
        # cap, the one that overflows least (so that patience counts progress towards a feasible plan)
        overflow = float(np.maximum(tiling.counts - caps, 0.0).sum())
        return (int(imb > threshold), overflow, float(times.max()), imb)

    # the Voronoi start is kept to fall back on
    start = (rank(history[0]), 0, list(tiling.regions), tiling.labels.copy(), times.copy())
    best = start
    damp = np.ones(m_count)  # per-region step factor, halved when the region's move flips
    # whether a region's mean camera density gives its steps (else the cameras that must cross)
    trust_density = np.zeros(m_count, dtype=np.bool_)
    last_dir = np.zeros(m_count, dtype=np.int64)
    shed_factor = np.ones(m_count)  # the same for the moves that shed an edge's overflow
    overshot = np.zeros(m_count, dtype=np.bool_)
    n_total = xy.shape[0]
    density_all = n_total / max(tiling.bounds_poly.area, 1e-300)
    converged = history[0] <= threshold
    it = 0
    while not converged and it < max_iterations and it - best[1] < patience:
        it += 1
        finite = np.isfinite(times)
        shedding = not finite.all()
        if shedding:
            over = np.where(finite, -np.inf, tiling.counts - caps)
            # shed the overflow only (the step aims at the cap, t_ref = inf): aiming at the
            # others' mean time overshot tight caps, the cameras shed overflowing a neighbour
            m_star, direction = int(np.argmax(over)), -1
            t_ref = math.inf
        else:
            t_ref = float(times[~idle].mean()) if (~idle).any() else float(times.mean())
            dev = np.where(idle, 0.0, times - t_ref)
            m_star = int(np.argmax(np.abs(dev)))
            direction = -1 if dev[m_star] > 0 else 1
        if not shedding:  # (the shedding factor is set after the move, by its outcome)
            if last_dir[m_star] == -direction:
                damp[m_star] = max(damp[m_star] * 0.5, MIN_STEP_FRACTION)
            elif last_dir[m_star] == direction:
                damp[m_star] = min(damp[m_star] * 2.0, 1.0)
        last_dir[m_star] = direction
        factor = shed_factor[m_star] if shedding else damp[m_star]
        # an overflowing region sheds to the neighbours with room if it has any (shed to a full
        # one, its cameras only move the overflow on: tight caps cycled without this)
        room = set(np.flatnonzero(tiling.counts < caps).tolist()) if shedding and direction < 0 else None
        auto = None
        if step is None:
            auto = _newton_step(tiling, oracles[m_star], m_star, t_ref, caps[m_star], n_total, density_all,
                                d0, direction, room, bool(trust_density[m_star]))
            d = factor * auto.distance
        else:
            d = factor * d0
        before = int(tiling.counts[m_star])
        if direction < 0:
            changed = tiling.shrink(m_star, float(d), room)
            if not changed:
                changed = _regrow_empty(tiling, m_star, float(d), exy)
        else:
            changed = tiling.grow(m_star, float(d), (float(exy[m_star, 0]), float(exy[m_star, 1])))
        if shedding:
            # shed more than its overflow (into neighbours that may overflow in turn): its next
            # shedding step is halved; shed too little (the strip held fewer cameras than its
            # density promised): doubled, or ×1.25 after an overshoot, so that the two bracket
            # the step and do not alternate between the same two widths
            if tiling.counts[m_star] < caps[m_star]:
                shed_factor[m_star] = max(shed_factor[m_star] * 0.5, MIN_STEP_FRACTION)
                overshot[m_star] = True
            elif tiling.counts[m_star] > caps[m_star]:
                grow = 1.25 if overshot[m_star] else 2.0
                shed_factor[m_star] = min(shed_factor[m_star] * grow, MAX_STEP_FACTOR)
        if auto is not None:
            if auto.by_density:  # trusted while it moves about the cameras it aims at
                moved = abs(int(tiling.counts[m_star]) - before) / factor
                trust_density[m_star] = auto.cameras / DENSITY_TRUST <= moved <= auto.cameras * DENSITY_TRUST
            else:
                trust_density[m_star] = auto.density_agrees
        for j in changed:
            times[j] = oracles[j].completion_time(int(tiling.counts[j]))
        idle = idle_edges(times, tiling.counts, first_camera)
        imb = working_imbalance(times, idle)
        history.append(imb)
        key = rank(imb)
        if key < best[0]:
            best = (key, it, list(tiling.regions), tiling.labels.copy(), times.copy())
        converged = imb <= threshold
    if best[0][2] > start[0][2]:  # never slower than the start, balanced or not
        best = start
    # of the plan returned, not of the last iteration: it may be the start or an earlier iteration's
    converged = best[0][0] == 0
    _, best_it, regions, labels, best_times = best
    return ArpResult(regions=regions, labels=labels, times=best_times, imbalance=history,
                     bounds=tuple(tiling.bounds_poly.bounds),  # type: ignore[arg-type]
                     step=d0, iterations=it, best_iteration=best_it, converged=converged,
                     start_times=start_times)
