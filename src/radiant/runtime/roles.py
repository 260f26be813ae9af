"""The hierarchy's roles as plain classes: :class:`Device`, :class:`Edge`, :class:`Cloud`.

No Ray here: the Ray executor wraps each role in a thin actor (``runtime.ray_executor``) and calls
the same methods. A role gets its state only through its constructor (a config dataclass) and the
messages of ``runtime.messages``; it returns messages. Nothing else passes between roles.

Privacy by construction: only a :class:`Device` opens images, and only its own, from its own
image folder. :class:`Edge` and :class:`Cloud` have no image access; aggregation trains on
renderings of models. The cloud plans through each edge's completion-time answers and receives
region-level results, never device-level camera assignments.

Work that must survive a crash is kept in the role's ``workdir`` (in the run folder): a device's
finished result, its initial points and its training checkpoints; an edge's assignment and the
device models it received; the cloud's edge models. A role restarted with the same config picks
up from there.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from radiant.aggregate.merge import CloudMergePolicy, EdgeMergePolicy
from radiant.aggregate.retrain import AggregateConfig, AggregationPart
from radiant.aggregate.strategy import FusionMode, ViewsCache, make_strategy
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.plan.edge import LocalEdge
from radiant.plan.planner import Planner, plan_regions
from radiant.plan.system import Edge as EdgeSpec
from radiant.plan.system import System
from radiant.runtime import store
from radiant.runtime.config import StepRule
from radiant.runtime.messages import (
    CloudResult,
    DeviceResult,
    DeviceTask,
    EdgeResult,
    EdgeSplit,
    PlanAnswer,
    PlanQuery,
    RegionAssignment,
    RegionPlan,
)
from radiant.sfm.resolution import DEFAULT_MAX_IMAGE_SIZE, sfm_downscale

Initializer = Callable[..., Any]  # radiant.sfm.initialize_points-compatible


class RoleFailure(RuntimeError):
    """A role cannot do its job (missing images, nothing to fuse...); the message says which role."""


def _fault(kind: str, name: str, workdir: Path | None, at_step: int | None) -> Callable[[int], None] | None:
    """A hook that kills this process once, at ``at_step`` (fault injection for tests and demos).
    A marker in ``workdir`` makes the restarted role run through."""
    if at_step is None:
        return None
    if workdir is None:
        raise ValueError(f"fault injection for {kind} {name} needs a run folder")
    marker = workdir / f"fault-injected-{kind}"

    def hook(step: int) -> None:
        if step >= at_step and not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{kind} {name}: killed at step {step}\n")
            os._exit(17)  # a dead worker process, as a crash or an OOM kill would leave it

    return hook


class _CpuClock:
    """CPU time of a role's work: the whole process's, every thread of it.

    Not the calling thread's alone, even for a one-thread role: the libraries a role calls compute
    on threads of their own (pycolmap's feature extraction and matching ran a quarter of a device's
    SfM CPU time off the calling thread, measured), and that work would queue on the emulated
    device's cores too; a calibration measures its jobs the same way. What this also counts of a
    Ray worker's own background threads is about 1 % (0.13 s per 10 s, docs/hierarchy.md)."""

    def __init__(self) -> None:  # the latency clock divides it by the role's threads
        self._t0 = time.process_time()

    def seconds(self) -> float:
        return time.process_time() - self._t0


def _threads(asked: int | None) -> int:
    """The threads a role computes with (torch's count when not asked)."""
    if asked:
        return int(asked)
    import torch

    return int(torch.get_num_threads())


def _warm(asked_threads: int | None) -> None:
    """Load and run the trainer once on synthetic views (torch, the native kernel, the optimiser;
    ``radiant.train.warmup``) on the role's threads, so that its first task pays no process start-up.
    Every role runs it in a fresh actor process: an edge's first retraining paid ~1.2 s of one-time
    imports (torch's optimiser imports ``torch._dynamo`` on first use) in a fusion of 50-120 steps
    (docs/plan.md, round nine)."""
    from radiant.train import set_threads
    from radiant.train.warmup import warm_up

    threads = _threads(asked_threads)
    set_threads(threads)  # also loads the native kernel
    warm_up(threads)


# ----------------------------------------------------------------------------- device
@dataclass(frozen=True)
class DeviceConfig:
    """Everything a device is built with: where its images are, how it trains."""

    name: str
    edge: str
    image_root: Path
    """The device's own image folder (on its own node)."""
    train: Any  # radiant.train.TrainConfig (kept untyped here so this module imports without torch)
    downscale: float = 1.0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sfm: Mapping[str, Any] = field(default_factory=dict)
    workdir: Path | None = None
    """RUNDIR/devices/NAME: finished result, initial points, checkpoints (None: nothing kept)."""
    checkpoint_every: int = 0
    """Training checkpoint interval in steps (0: no checkpoints)."""
    identity: Mapping[str, Any] = field(default_factory=dict)
    """What else a saved result must match to be reused (e.g. the scene's path)."""
    fault_step: int | None = None
    """Kill the device's process once at this training step (fault injection)."""
    step_rule: StepRule | None = None
    """The step count for the task's image count (None: ``train`` as given)."""

    def train_for(self, k: int) -> Any:
        """The TrainConfig of a task of ``k`` images."""
        if self.step_rule is None:
            return self.train
        return replace(self.train, **self.step_rule.schedule_fields(k, self.train.steps_scaler))


class Device:
    """A device: opens its own images, initialises (SfM on them) and trains its model."""

    def __init__(self, config: DeviceConfig, *, initializer: Initializer | None = None) -> None:
        self.config = config
        self.name = config.name
        self._initializer = initializer
        self.node_id = "local"
        self.log: list[str] = []

    def prepare(self) -> None:
        """Load the device's software before a task arrives (torch, SfM, the trainer, the native
        kernel) and run it once on synthetic views (``radiant.train.warmup``), as a real device
        has it loaded and warm: a task's time is then its work, not the start-up of a fresh
        process."""
        import radiant.sfm  # noqa: F401  (pycolmap)

        _warm(self.config.train.num_threads)

    def _key(self, task: DeviceTask) -> str:
        cfg = self.config
        from radiant.train.config import RUNTIME_ONLY_FIELDS

        train = {k: v for k, v in cfg.train_for(len(task.cameras)).to_dict().items() if k not in RUNTIME_ONLY_FIELDS}
        sfm = {k: v for k, v in cfg.sfm.items() if k != "num_threads"}
        cams = [[c.name, c.width, c.height, c.K.tolist(), c.viewmat.tolist()] for c in task.cameras]
        return store.fingerprint({"cameras": cams, "downscale": cfg.downscale, "train": train, "sfm": sfm,
                                  "background": list(cfg.background), **dict(cfg.identity)})

    def _images(self, task: DeviceTask, downscale: float, *, uint8: bool = False
                ) -> tuple[list[Camera], list[np.ndarray]]:
        """The task's cameras at 1/``downscale`` size and this device's own images for them
        (float32 in [0, 1], or uint8: a quarter of the memory, for SfM at full size)."""
        from radiant.data.images import ImageLoader
        from radiant.data.scene import Scene

        root = Path(self.config.image_root)
        missing = [c.name for c in task.cameras if not (root / c.name).is_file()]
        if missing:
            raise RoleFailure(f"device {self.name} (node {self.node_id}): {len(missing)} of its images are missing "
                              f"under {root}: {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}")
        scene = Scene(root=root, cameras=list(task.cameras), image_dir=root, background=self.config.background)
        loader = ImageLoader(scene, downscale, memory_cache_bytes=0)
        names = [c.name for c in task.cameras]
        load = loader.load_uint8 if uint8 else loader.load
        return [loader.camera(n) for n in names], [load(n) for n in names]

    def run(self, task: DeviceTask) -> DeviceResult:
        """Train on the task's cameras; reuse a finished result, or resume from a checkpoint."""
        cfg = self.config
        if task.device != self.name or task.edge != cfg.edge:
            raise RoleFailure(f"device {self.name}: got the task of device {task.device} of edge {task.edge}")
        key = self._key(task)
        wd = Path(cfg.workdir) if cfg.workdir is not None else None
        if wd is not None:
            saved = store.load_message(wd / "result.rdnt", DeviceResult, key)
            if saved is not None:
                self.log.append(f"device {self.name}: reused its finished result ({len(saved.model)} Gaussians)")
                return replace(saved, reused=True, node_id=self.node_id)
        if not task.cameras:
            return DeviceResult(self.name, cfg.edge, GaussianModel.empty(), (), 0.0, 0.0, node_id=self.node_id,
                                message=f"device {self.name}: empty model: no cameras assigned")
        result = self._train(task, key, wd)
        if wd is not None:
            store.save_message(wd / "result.rdnt", result, key)
        return result

    def _train(self, task: DeviceTask, key: str, wd: Path | None) -> DeviceResult:
        from radiant.train import train_from_images
        from radiant.train.checkpoint import FILENAME as CKPT

        cfg = self.config
        cpu = _CpuClock()
        cameras, images = self._images(task, cfg.downscale)
        train_cfg = cfg.train_for(len(task.cameras))
        resume = None
        if wd is not None and cfg.checkpoint_every > 0:
            ckpt_dir = wd / "checkpoint" / key
            train_cfg = replace(train_cfg, checkpoint_every=cfg.checkpoint_every, checkpoint_dir=str(ckpt_dir))
            if (ckpt_dir / CKPT).is_file():
                resume = ckpt_dir / CKPT
        resumed_step, cpu_before = 0, 0.0
        if resume is not None:
            from radiant.train.checkpoint import load_checkpoint

            ckpt = load_checkpoint(resume)
            # the training CPU time up to the checkpoint: this attempt's clock starts after it, and the
            # latency must count the work once, as an uninterrupted run would (work after the last
            # checkpoint is redone and counted in this attempt)
            resumed_step, cpu_before = int(ckpt["step"]), float(ckpt.get("cpu_seconds", 0.0))
            del ckpt
        initializer = store.cached_initializer(wd / f"init-{key}.npz", self._initializer) if wd is not None \
            else self._initializer
        fault = _fault("device", self.name, wd, cfg.fault_step)
        if wd is not None:  # the device's own record of every training attempt (what was redone)
            wd.mkdir(parents=True, exist_ok=True)
            with open(wd / "attempts.log", "a") as fh:
                fh.write(f"train from step {resumed_step} on node {self.node_id} (pid {os.getpid()})\n")

        def progress(rec: dict) -> None:
            if fault is not None:
                fault(int(rec["step"]))

        # SfM sees the device's images at the size SfM needs, not at the training downscale
        sfm_cameras: list[Camera] | None = None
        sfm_images: list[np.ndarray] | None = None
        sfm_ds = sfm_downscale(task.cameras, int(cfg.sfm.get("max_image_size", DEFAULT_MAX_IMAGE_SIZE)))
        if resume is None and abs(sfm_ds - cfg.downscale) > 1e-9:
            sfm_cameras, sfm_images = self._images(task, sfm_ds, uint8=True)
        job = train_from_images(cameras, images, train_cfg, init="sfm", sfm_options=dict(cfg.sfm),
                                initializer=initializer, init_cameras=sfm_cameras, init_images=sfm_images,
                                progress=progress, resume=resume)
        del sfm_images
        init_s, init_method, n_points = job.init_s, job.init_method, job.n_points
        ir = job.init_result
        pairs = None if ir is None else int(ir.n_verified_pairs)
        sfm_long_side = 0 if ir is None else max(max(c.width, c.height) for c in (sfm_cameras or cameras))
        if resume is not None:  # the initial points were made before the crash: report them as they were
            kept = store.kept_init(wd / f"init-{key}.npz") if wd is not None else None
            if kept is not None:
                init_s, init_method, n_points = kept.seconds, kept.method, kept.points
                # (an initialisation kept before its CPU time was recorded: its wall time stands in)
                cpu_before += kept.seconds if kept.cpu_seconds is None else kept.cpu_seconds
            self.log.append(f"device {self.name}: resumed from its checkpoint at step {resumed_step}")
        threads = _threads(train_cfg.num_threads)
        msg = job.message
        return DeviceResult(self.name, cfg.edge, job.model, tuple(cameras), float(init_s), float(job.train_s),
                            cpu_s=cpu.seconds() + cpu_before, threads=threads, steps=int(job.steps),
                            init_method=str(init_method), n_points=int(n_points), n_verified_pairs=pairs,
                            sfm_long_side=sfm_long_side,
                            message=msg and f"device {self.name}: {msg}", node_id=self.node_id,
                            resumed_from_step=int(resumed_step))


# ----------------------------------------------------------------------------- edge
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


class Edge:
    """An edge server: answers planning queries with RTP over its devices, splits its region into
    device tasks, receives device models and fuses them. No image access."""

    def __init__(self, config: EdgeConfig, *, views_cache: ViewsCache | None = None) -> None:
        self.config = config
        self.name = config.spec.name
        self.up = np.asarray(config.up, dtype=np.float64)
        self._oracle = LocalEdge(config.spec, config.allocator)
        self._views_cache = views_cache
        self._assignment: RegionAssignment | None = None
        self._inbox = store.Inbox(self._path("received"), DeviceResult, [d.name for d in config.spec.devices])
        self.node_id = "local"

    def _path(self, *parts: str) -> Path | None:
        return None if self.config.workdir is None else Path(self.config.workdir, *parts)

    def prepare(self) -> None:
        """Warm the fusion's software before device models arrive (:func:`_warm`); a merge needs none."""
        if self.config.fusion == "aggregate":
            _warm(self.config.aggregation.num_threads)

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
        fault = _fault("edge", self.name, None if cfg.workdir is None else Path(cfg.workdir), cfg.fault_step)
        aggregation = cfg.aggregation
        progress = None if fault is None else (lambda rec: fault(int(rec["step"])))
        strategy = make_strategy(cfg.fusion, aggregation=aggregation, up=self.up, views_cache=self._views_cache,
                                 merge_policy=EdgeMergePolicy(self._assignment.region), progress=progress)
        cpu = _CpuClock()
        out = strategy.fuse([AggregationPart(r.device, r.model, r.cameras) for r in res])
        if fault is not None:  # a fusion that retrained fewer steps (or none: a merge, no overlap) dies before it delivers
            fault(cfg.fault_step or 0)
        # the edge model stands for the cameras of the devices that produced something
        cameras = tuple(c for r in res if len(r.model) > 0 for c in r.cameras)
        notes = "; ".join(r.message for r in res if r.message)
        return EdgeResult(self.name, out.model, cameras, out.seconds, cpu_s=cpu.seconds(),
                          threads=_threads(aggregation.num_threads), render_s=out.render_s, retrain_s=out.retrain_s,
                          mode=out.mode, gaussians_in=out.gaussians_in, pruned=out.pruned, parts=len(res),
                          message=notes, node_id=self.node_id, fusion=dict(out.details))


# ----------------------------------------------------------------------------- cloud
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


class Cloud:
    """The cloud: plans regions with the edges' completion-time answers (ARP or the even
    baseline), receives edge models, fuses them into the global model. No image access."""

    def __init__(self, config: CloudConfig, *, views_cache: ViewsCache | None = None) -> None:
        if config.planner not in ("radiant", "even"):
            raise ValueError(f"unknown planner {config.planner!r} (radiant or even)")
        self.config = config
        self.up = np.asarray(config.up, dtype=np.float64)
        self._views_cache = views_cache
        self._plan: RegionPlan | None = None
        self._inbox = store.Inbox(self._path("received"), EdgeResult, [e.name for e in config.system.edges])
        self.node_id = "local"

    def _path(self, *parts: str) -> Path | None:
        return None if self.config.workdir is None else Path(self.config.workdir, *parts)

    def prepare(self) -> None:
        """Warm the fusion's software before edge models arrive (:func:`_warm`); a merge needs none."""
        if self.config.fusion == "aggregate":
            _warm(self.config.aggregation.num_threads)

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
        cpu = _CpuClock()
        out = strategy.fuse([AggregationPart(r.edge, r.model, r.cameras) for r in res])
        notes = "; ".join(r.message for r in res if r.message)
        return CloudResult(out.model, out.seconds, out.mode, cpu_s=cpu.seconds(),
                           threads=_threads(cfg.aggregation.num_threads), gaussians_in=out.gaussians_in,
                           pruned=out.pruned, parts=len(res), message=notes, node_id=self.node_id,
                           fusion=dict(out.details))
