"""End-to-end planning: system + camera ground positions -> regions, device sub-regions, times.

``planner="radiant"``: ARP over the edges (each edge answering with RTP); ``"even"``: the
paper's baseline — Voronoi regions without balancing and each edge's cameras split
equally over its devices. Both use the same sub-region rule and the same cost model, so
their predicted latencies compare like for like.

Predicted end-to-end latency = ``max_m T^m + F_cloud(|C|)``: the slowest edge (which
already includes its upload to the cloud) followed by the cloud aggregation.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from shapely.geometry.base import BaseGeometry

from radiant.plan.arp import (
    ArpResult,
    InfeasibleSystemError,
    _check_total_capacity,
    check_feasible,
    imbalance,
    run_arp,
    voronoi_plan,
)
from radiant.plan.edge import EdgeOracle, EdgePlan, LocalEdge
from radiant.plan.geometry import polygon_rings
from radiant.plan.system import System

FloatArray = npt.NDArray[np.float64]
Planner = Literal["radiant", "even"]


@dataclass
class Plan:
    planner: str
    edge_xy: FloatArray  # (M, 2)
    regions: list[BaseGeometry]  # (M,) region polygons
    edges: list[EdgePlan]  # (M,) per-edge cameras, devices and times
    imbalance: list[float]  # per iteration ([0] = Voronoi start; one value for "even")
    cloud_aggregate: float  # seconds
    bounds: tuple[float, float, float, float]
    step: float | None  # ARP's initial d (None for "even")
    iterations: int
    converged: bool
    start_times: FloatArray  # (M,) T^m of the Voronoi start

    @property
    def edge_times(self) -> FloatArray:
        return np.array([e.times.total for e in self.edges])

    @property
    def predicted_latency(self) -> float:
        return float(self.edge_times.max()) + self.cloud_aggregate

    @property
    def idle_edges(self) -> list[str]:
        """The edges given no camera (ARP leaves an edge empty where its first camera would already
        make it the slowest, ``arp.idle_edges``); imbalances are taken over the others."""
        return [e.edge for e in self.edges if len(e.cameras) == 0]

    @property
    def final_imbalance(self) -> float:
        """:func:`imbalance` of the edges that were given cameras."""
        idle = set(self.idle_edges)
        working = np.array([e.edge not in idle for e in self.edges], dtype=bool)
        return imbalance(self.edge_times[working] if working.any() else self.edge_times)

    def to_json(self, names: Sequence[str]) -> dict[str, Any]:
        """The ``plan.json`` document of DESIGN.md §3 (camera indices -> image names)."""
        by_index = np.empty(len(names), dtype=object)  # one fancy index per camera list
        by_index[:] = names

        def cams(ids: npt.NDArray[np.int64]) -> list[str]:
            return by_index[np.asarray(ids, dtype=np.int64)].tolist()  # type: ignore[no-any-return]

        regions = []
        for geom, e, pos in zip(self.regions, self.edges, self.edge_xy, strict=True):
            parts = polygon_rings(geom)
            largest = max(parts, key=lambda rings: _ring_area(rings[0]))[0] if parts else []
            regions.append({
                "edge": e.edge,
                "position": [float(pos[0]), float(pos[1])],
                "polygon": largest,
                "parts": parts,
                "cameras": cams(e.cameras),
                "predicted": {"train": e.times.train, "aggregate": e.times.aggregate,
                              "com": e.times.com, "total": e.times.total},
                "devices": [{
                    "device": d.device,
                    "cameras": cams(d.cameras),
                    "predicted": {"init": d.times.init, "train": d.times.train, "com": d.times.com,
                                  "total": d.times.total},
                } for d in e.devices],
            })
        return {
            "planner": self.planner,
            "regions": regions,
            "imbalance": [None if not math.isfinite(v) else v for v in self.imbalance],
            # the returned plan's (ARP keeps its best iteration, which need not be the last)
            "final_imbalance": None if not math.isfinite(self.final_imbalance) else self.final_imbalance,
            "predicted_latency": self.predicted_latency,
            "cloud": {"aggregate": self.cloud_aggregate},
            "bounds": list(self.bounds),
            "arp": {"step": self.step, "iterations": self.iterations, "converged": self.converged},
        }


def _ring_area(ring: list[list[float]]) -> float:
    a = np.asarray(ring)
    if a.shape[0] < 3:
        return 0.0
    x, y = a[:, 0], a[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)


@dataclass
class RegionTiling:
    """The cloud's half of a plan: regions over the edges and region-level times only."""

    planner: str
    edge_xy: FloatArray  # (M, 2)
    regions: list[BaseGeometry]  # (M,)
    labels: npt.NDArray[np.int64]  # (N,) region index per camera
    times: FloatArray  # (M,) predicted T^m
    imbalance: list[float]  # per iteration ([0] = Voronoi start; one value for "even")
    bounds: tuple[float, float, float, float]
    step: float | None  # ARP's initial d (None for "even")
    iterations: int
    converged: bool
    start_times: FloatArray  # (M,) T^m of the Voronoi start
    cloud_aggregate: float  # predicted seconds of the cloud's fusion


def check_camera_xy(camera_xy: npt.ArrayLike) -> FloatArray:
    xy = np.ascontiguousarray(camera_xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] == 0:
        raise ValueError(f"need camera ground positions of shape (N, 2), N >= 1 (got {xy.shape})")
    if not np.all(np.isfinite(xy)):
        raise ValueError("camera ground positions must be finite")
    return xy


@contextmanager
def _named(system: System) -> Iterator[None]:
    """An InfeasibleSystemError raised inside names the system file."""
    try:
        yield
    except InfeasibleSystemError as exc:
        raise InfeasibleSystemError(f"{system.source}: {exc}") from None


def check_system_capacity(system: System, n: int, *, memory_caps: bool = True) -> None:
    """InfeasibleSystemError naming the system file unless its devices can hold ``n`` cameras in all.

    ``memory_caps=False`` counts the ``max_images`` caps only: an upper bound on what the devices
    hold, known from the file alone, where a ``max_gaussians`` cap needs the model size per image
    that a calibration measures. A run checks that bound before calibrating and the whole caps
    after it, so an impossible system is refused before any work and before its run folder exists."""
    total = 0.0
    for edge in system.edges:
        for device in edge.devices:
            cap = device.cls.image_cap() if memory_caps else device.cls.max_images
            total += math.inf if cap is None else float(cap)
    with _named(system):
        _check_total_capacity(total, n)


def plan_regions(camera_xy: npt.ArrayLike, system: System, oracles: Sequence[EdgeOracle],
                 planner: Planner = "radiant", *, seed: int = 0, step: float | None = None,
                 threshold: float | None = None, max_iterations: int | None = None) -> RegionTiling:
    """Regions over the cameras (N, 2): ARP balancing the edges' answers (``planner="radiant"``)
    or the unbalanced Voronoi tiling (``"even"``). ``oracles`` answer ``completion_time(k)`` and
    ``capacity()`` per edge, in the system's edge order: local :class:`LocalEdge` objects when
    planning offline, the real edges (through the transport) at run time."""
    xy = check_camera_xy(camera_xy)
    if len(oracles) != len(system.edges):
        raise ValueError(f"{system.source}: {len(oracles)} edge oracles for {len(system.edges)} edges")
    edge_xy = system.edge_positions(xy)
    if planner == "radiant":
        with _named(system):  # (run_arp checks the capacities itself)
            res: ArpResult = run_arp(
                xy, edge_xy, oracles,
                threshold=system.arp.threshold if threshold is None else threshold,
                max_iterations=system.arp.max_iterations if max_iterations is None else max_iterations,
                step=system.arp.step if step is None else step, seed=seed)
        regions, labels, bounds, times = res.regions, res.labels, res.bounds, res.times
        history, d0, iterations, converged = res.imbalance, res.step, res.iterations, res.converged
        start = res.start_times
    elif planner == "even":
        with _named(system):
            check_feasible(oracles, xy.shape[0])
        tiling = voronoi_plan(xy, edge_xy)
        regions, labels = tiling.regions, tiling.labels
        bounds = tiling.bounds_poly.bounds  # type: ignore[assignment]
        start = np.array([o.completion_time(int(c)) for o, c in zip(oracles, tiling.counts, strict=True)])
        times = start.copy()
        history, d0, iterations, converged = [imbalance(start)], None, 0, False
    else:
        raise ValueError(f"unknown planner {planner!r} (radiant or even)")
    b4 = (float(bounds[0]), float(bounds[1]), float(bounds[2]), float(bounds[3]))
    return RegionTiling(planner, edge_xy, list(regions), np.asarray(labels, dtype=np.int64),
                        np.asarray(times, dtype=np.float64), list(history), b4, d0, iterations, converged,
                        np.asarray(start, dtype=np.float64), system.cloud.aggregate_s.at(xy.shape[0]))


def make_plan(camera_xy: npt.ArrayLike, system: System, planner: Planner = "radiant", *,
              seed: int = 0, step: float | None = None, threshold: float | None = None,
              max_iterations: int | None = None) -> Plan:
    """Plan cameras (N, 2) over the system's edges and devices."""
    xy = check_camera_xy(camera_xy)
    if planner not in ("radiant", "even"):
        raise ValueError(f"unknown planner {planner!r} (radiant or even)")
    oracles = [LocalEdge(e, "rtp" if planner == "radiant" else "even") for e in system.edges]
    rt = plan_regions(xy, system, oracles, planner, seed=seed, step=step, threshold=threshold,
                      max_iterations=max_iterations)
    edges = []
    for m, oracle in enumerate(oracles):
        ids = np.flatnonzero(rt.labels == m).astype(np.int64)
        try:
            edges.append(oracle.plan(ids, xy[ids]))
        except ValueError as exc:
            raise ValueError(f"{system.source}: {exc} under the {planner} plan") from None
    return Plan(rt.planner, rt.edge_xy, rt.regions, edges, rt.imbalance, rt.cloud_aggregate, rt.bounds, rt.step,
                rt.iterations, rt.converged, rt.start_times)
