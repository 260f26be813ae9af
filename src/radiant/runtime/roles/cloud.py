"""The cloud: ARP over the edges' answers, the region assignments, and the fusion of the edges' models
(no image access, no device-level assignment)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from radiant.aggregate.merge import CloudMergePolicy
from radiant.aggregate.retrain import AggregateConfig, AggregationPart
from radiant.aggregate.strategy import FusionMode, ViewsCache, make_strategy
from radiant.data.camera import Camera
from radiant.plan.planner import Planner, plan_regions
from radiant.plan.system import System
from radiant.runtime import store
from radiant.runtime.messages import (
    CloudResult,
    EdgeResult,
    PlanAnswer,
    PlanQuery,
    RegionAssignment,
    RegionPlan,
)
from radiant.runtime.roles.common import (
    CpuClock,
    FusionRole,
    RoleFailure,
    compute_threads,
)


@dataclass(frozen=True)
class CloudConfig:
    system: System
    up: tuple[float, float, float]
    planner: Planner = "radiant"
    fusion: FusionMode = "aggregate"
    aggregation: AggregateConfig = field(default_factory=AggregateConfig)
    seed: int = 0
    workdir: Path | None = None
    """RUNDIR/cloud: the region plan and the edge models received."""


class EdgeOracle:
    """The cloud's view of one edge while planning: a question out, a number back (both messages)."""

    def __init__(self, name: str, ask: Callable[[PlanQuery], PlanAnswer]) -> None:
        self.name = name
        self._ask = ask

    def completion_time(self, n_cameras: int) -> float:
        return float(self._ask(PlanQuery(self.name, int(n_cameras))).value)

    def capacity(self) -> float:
        return float(self._ask(PlanQuery(self.name, 0, "capacity")).value)


def cloud_threads(asked: int | None) -> int:
    """The threads the cloud fuses with: as asked, else every core of the machine it runs on."""
    return int(asked) if asked else max(1, os.cpu_count() or 1)


class Cloud(FusionRole):
    """The cloud: plans regions with the edges' completion-time answers (ARP or the even
    baseline), receives edge models, fuses them into the global model. No image access."""

    config: CloudConfig

    def __init__(self, config: CloudConfig, *, views_cache: ViewsCache | None = None) -> None:
        if config.planner not in ("radiant", "even"):
            raise ValueError(f"unknown planner {config.planner!r} (radiant or even)")
        if config.aggregation.num_threads is None:
            # all of its node's cores: it fuses once every edge is done, when no role of the run still
            # computes. Asked for explicitly, because torch's own count in a Ray actor is the one core
            # Ray's OMP_NUM_THREADS gives it (the cloud retrained on one thread until session 18)
            config = replace(config, aggregation=replace(config.aggregation, num_threads=cloud_threads(None)))
        self.config = config
        self.up = np.asarray(config.up, dtype=np.float64)
        self._views_cache = views_cache
        self._plan: RegionPlan | None = None
        self._inbox = store.Inbox(self._path("received"), EdgeResult, [e.name for e in config.system.edges])
        self.node_id = "local"

    def plan(self, camera_xy: np.ndarray, oracles: Sequence[EdgeOracle]) -> RegionPlan:
        """Regions over the training cameras' ground positions [N, 2], from the edges' answers."""
        t0 = time.perf_counter()
        sysm = self.config.system
        rt = plan_regions(camera_xy, sysm, oracles, self.config.planner, seed=self.config.seed)
        self._inbox.clear()  # a new plan starts a new round
        self._plan = RegionPlan(rt.planner, tuple(e.name for e in sysm.edges), rt.edge_xy, tuple(rt.regions),
                                rt.labels, rt.times, tuple(rt.imbalance), rt.bounds, rt.step, rt.iterations,
                                rt.converged, rt.start_times, rt.cloud_aggregate, time.perf_counter() - t0)
        if (p := self._path("region_plan.rdnt")) is not None:
            store.save_message(p, self._plan)
        return self._plan

    def adopt_plan(self, plan: RegionPlan) -> None:
        """A region plan made earlier (a cloud restarted for another fusion of the same devices)."""
        self._plan = plan

    def _region_plan(self) -> RegionPlan:
        if self._plan is None and (p := self._path("region_plan.rdnt")) is not None and p.is_file():
            self._plan = store.load_message(p, RegionPlan)
        if self._plan is None:
            raise RoleFailure("cloud: no region plan yet (plan first)")
        return self._plan

    def assignments(self, cameras: Sequence[Camera], camera_xy: np.ndarray) -> list[RegionAssignment]:
        """One assignment per edge: its region and the cameras in it."""
        rp = self._region_plan()
        xy = np.asarray(camera_xy, dtype=np.float64)
        out = []
        for m, name in enumerate(rp.edge_names):
            ids = np.flatnonzero(rp.labels == m)
            out.append(RegionAssignment(name, rp.regions[m], tuple(cameras[int(i)] for i in ids), xy[ids]))
        return out

    def receive(self, result: EdgeResult) -> None:
        if result.edge not in {e.name for e in self.config.system.edges}:
            raise RoleFailure(f"cloud: received the model of unknown edge {result.edge}")
        self._inbox.put(result.edge, result)

    def fuse(self) -> CloudResult:
        res = self._inbox.all()
        if not res:
            raise RoleFailure("cloud: no edge models to fuse")
        rp = self._region_plan()
        cfg = self.config
        strategy = make_strategy(cfg.fusion, aggregation=cfg.aggregation, up=self.up, views_cache=self._views_cache,
                                 merge_policy=CloudMergePolicy(dict(zip(rp.edge_names, rp.regions, strict=True))))
        cpu = CpuClock()
        out = strategy.fuse([AggregationPart(r.edge, r.model, r.cameras) for r in res])
        notes = "; ".join(r.message for r in res if r.message)
        return CloudResult(out.model, out.seconds, out.mode, cpu_s=cpu.seconds(),
                           threads=compute_threads(cfg.aggregation.num_threads), gaussians_in=out.gaussians_in,
                           pruned=out.pruned, parts=len(res), message=notes, node_id=self.node_id,
                           fusion=dict(out.details))
