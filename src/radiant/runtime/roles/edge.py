"""An edge server: RTP over its devices, their tasks, and the fusion of their models (no image access)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from radiant.aggregate.merge import EdgeMergePolicy
from radiant.aggregate.retrain import AggregateConfig, AggregationPart
from radiant.aggregate.strategy import FusionMode, ViewsCache, make_strategy
from radiant.plan.edge import LocalEdge
from radiant.plan.system import Edge as EdgeSpec
from radiant.runtime import store
from radiant.runtime.messages import (
    DeviceResult,
    DeviceTask,
    EdgeResult,
    EdgeSplit,
    PlanAnswer,
    PlanQuery,
    RegionAssignment,
)
from radiant.runtime.roles.common import (
    CpuClock,
    FusionRole,
    RoleFailure,
    compute_threads,
    fault_hook,
)


@dataclass(frozen=True)
class EdgeConfig:
    spec: EdgeSpec
    up: tuple[float, float, float]
    allocator: Literal["rtp", "even"] = "rtp"
    fusion: FusionMode = "aggregate"
    aggregation: AggregateConfig = field(default_factory=AggregateConfig)
    workdir: Path | None = None
    """RUNDIR/edges/NAME: the assignment and the device models received."""
    fault_step: int | None = None
    """Kill the edge's process once at this aggregation step, or when its fusion ends before that step
    (fault injection)."""


class Edge(FusionRole):
    """An edge server: answers planning queries with RTP over its devices, splits its region into
    device tasks, receives device models and fuses them. No image access."""

    config: EdgeConfig

    def __init__(self, config: EdgeConfig, *, views_cache: ViewsCache | None = None) -> None:
        self.config = config
        self.name = config.spec.name
        self.up = np.asarray(config.up, dtype=np.float64)
        self._oracle = LocalEdge(config.spec, config.allocator)
        self._views_cache = views_cache
        self._assignment: RegionAssignment | None = None
        self._inbox = store.Inbox(self._path("received"), DeviceResult, [d.name for d in config.spec.devices])
        self.node_id = "local"

    def answer(self, query: PlanQuery) -> PlanAnswer:
        """The only thing the cloud asks while planning: T^m for a camera count, or the capacity."""
        if query.question == "capacity":
            return PlanAnswer(self.name, self._oracle.capacity())
        return PlanAnswer(self.name, self._oracle.completion_time(int(query.n_cameras)))

    def assign(self, assignment: RegionAssignment) -> EdgeSplit:
        """RTP over the region's cameras: one task per device (consecutive runs along the longer axis)."""
        if assignment.edge != self.name:
            raise RoleFailure(f"edge {self.name}: got the region of edge {assignment.edge}")
        self._assignment = assignment
        self._inbox.clear()  # a new assignment starts a new round: no device model of an earlier run is fused
        if (p := self._path("assignment.rdnt")) is not None:
            store.save_message(p, assignment)
        ids = np.arange(len(assignment.cameras), dtype=np.int64)
        plan = self._oracle.plan(ids, np.asarray(assignment.camera_xy, dtype=np.float64).reshape(-1, 2))
        tasks = tuple(DeviceTask(d.device, self.name, tuple(assignment.cameras[int(i)] for i in d.cameras),
                                 {"init": d.times.init, "train": d.times.train, "com": d.times.com,
                                  "total": d.times.total})
                      for d in plan.devices)
        return EdgeSplit(self.name, tasks, plan)

    def receive(self, result: DeviceResult) -> None:
        """Keep a device's model (in memory and in the run folder, for a restart)."""
        devices = {d.name for d in self.config.spec.devices}
        if result.edge != self.name or result.device not in devices:
            raise RoleFailure(f"edge {self.name}: received the model of device {result.device} of edge {result.edge}")
        self._inbox.put(result.device, result)

    def fuse(self) -> EdgeResult:
        """Fuse the received device models into the edge model (the strategy of the configured mode)."""
        res = self._inbox.all()
        if not res:
            raise RoleFailure(f"edge {self.name}: no device results to fuse")
        if self._assignment is None and (p := self._path("assignment.rdnt")) is not None and p.is_file():
            self._assignment = store.load_message(p, RegionAssignment)
        if self._assignment is None:
            raise RoleFailure(f"edge {self.name}: fusing before it was assigned a region")
        cfg = self.config
        fault = fault_hook("edge", self.name, None if cfg.workdir is None else Path(cfg.workdir), cfg.fault_step)
        aggregation = cfg.aggregation
        progress = None if fault is None else (lambda rec: fault(int(rec["step"])))
        strategy = make_strategy(cfg.fusion, aggregation=aggregation, up=self.up, views_cache=self._views_cache,
                                 merge_policy=EdgeMergePolicy(self._assignment.region), progress=progress)
        cpu = CpuClock()
        out = strategy.fuse([AggregationPart(r.device, r.model, r.cameras) for r in res])
        if fault is not None:  # a fusion that retrained fewer steps (or none: a merge, no overlap) dies before it delivers
            fault(cfg.fault_step or 0)
        # the edge model stands for the cameras of the devices that produced something
        cameras = tuple(c for r in res if len(r.model) > 0 for c in r.cameras)
        notes = "; ".join(r.message for r in res if r.message)
        return EdgeResult(self.name, out.model, cameras, out.seconds, cpu_s=cpu.seconds(),
                          threads=compute_threads(aggregation.num_threads), render_s=out.render_s, retrain_s=out.retrain_s,
                          mode=out.mode, gaussians_in=out.gaussians_in, pruned=out.pruned, parts=len(res),
                          message=notes, node_id=self.node_id, fusion=dict(out.details))
