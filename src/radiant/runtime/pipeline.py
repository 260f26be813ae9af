"""The pipeline schedule, written once (paper Fig. 5); an executor only says how a role's method is called.

    setup     scene, system, role configs
    plan      cloud runs ARP (or the even planner) asking each edge for its completion time
    assign    cloud -> edge: its region and cameras; edge -> device: its RTP run of cameras
    devices   every device: init (SfM on its own images), train, upload to its edge
    edges     each edge fuses as soon as its own devices are done, uploads to the cloud
    cloud     fuses the edge models -> global model
    evaluate  the experimenter scores the global model on the held-out test views
    export    plan.json, latency.json, metrics.json, global.ply, report.md

The schedule is a dependency graph, not a sequence of barriers: it hands every call to the
:class:`~radiant.runtime.runner.RoleRunner` with the handles of what it depends on. The local
runner computes each call at once, in this order; the Ray runner starts them all and Ray runs each
when its inputs exist, so devices train in parallel and an edge fuses while others still train.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from radiant._text import counted
from radiant.aggregate.strategy import FusionMode
from radiant.errors import RunFailure
from radiant.gaussians import GaussianModel
from radiant.plan import check_system_capacity
from radiant.plan.system import System
from radiant.runtime.calibration import ProfileChoice
from radiant.runtime.config import RunConfig
from radiant.runtime.evaluation import Evaluator
from radiant.runtime.inputs import check_run_inputs
from radiant.runtime.messages import (
    CloudResult,
    DeviceResult,
    EdgeResult,
    EdgeSplit,
    RegionAssignment,
    RegionPlan,
)
from radiant.runtime.progress import DeviceProgress, finished_devices
from radiant.runtime.runner import Handle, RoleRunner
from radiant.runtime.settings import (
    RoleSettings,
    device_settings_changes,
    recorded_device_settings,
    settings_line,
)
from radiant.runtime.store import clear_run_results, write_json
from radiant.runtime.transport import Link, Transport

Log = Callable[[str], None]


def print_log(msg: str) -> None:
    print(f"[radiant] {msg}", file=sys.stderr, flush=True)


@dataclass
class FusionOutcome:
    """One way of fusing the device results into a global model, as the transport delivered it."""

    edge_results: dict[str, EdgeResult]
    cloud: CloudResult
    transport: Transport
    device_results: dict[str, DeviceResult] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    """Roles that failed past their retries -> the error."""

    @property
    def model(self) -> GaussianModel:
        return self.cloud.model

    def whole(self, what: str) -> FusionOutcome:
        """This outcome if every role's result reached the cloud; else RunFailure naming ``what``
        and what failed (a fusion short of an edge would be scored as a whole one, with fewer
        Gaussians and a lower PSNR)."""
        if self.failed:
            raise RunFailure(f"{what}: " + "; ".join(f"{k}: {v}" for k, v in self.failed.items())
                             + " (a fusion without it would be scored as if whole)")
        return self


def save_edge_models(outcome: FusionOutcome, out: Path) -> None:
    """Each edge's model as ``out/edge_models/EDGE.ply``, for ``radiant view RUNDIR --model EDGE``."""
    from radiant.gaussians.ply import save_ply

    for name, er in outcome.edge_results.items():
        if len(er.model):
            save_ply(er.model, out / "edge_models" / f"{name}.ply")


#: What :meth:`Pipeline.run` writes at the top of its run folder, besides plan.json.
RESULT_FILES = ("global.ply", "metrics.json", "latency.json", "report.md", "plan.png", "convergence.png",
                "edge_models")


class Pipeline:
    """Runs the hierarchy with a :class:`RoleRunner`. :meth:`run` for the whole pipeline, or the
    stages (:meth:`setup`, :meth:`plan`, :meth:`train_devices`, :meth:`fuse`, :meth:`evaluate`);
    what each role is given is :attr:`settings` (``runtime.settings``)."""

    scores_test_views: bool = True
    """Whether this pipeline will evaluate on the scene's test views (so a scene without any is
    refused before any work); a plan-only use sets it False."""

    def __init__(self, config: RunConfig, runner: RoleRunner, log: Log = print_log) -> None:
        self.cfg = config
        self.runner = runner
        self.log = log
        self.timings: dict[str, float] = {}
        self.reused: list[str] = []
        self.notes: list[str] = []
        self.device_handles: dict[str, Handle] = {}
        self.receipts: list[Handle] = []
        """The edges' and the cloud's receiving calls (:meth:`schedule_fusion`)."""

    @property
    def settings(self) -> RoleSettings:
        """What each role is given, by the configuration, scene and system as they are now (a bench may
        change ``cfg`` between fusions)."""
        return RoleSettings(self.cfg, self.scene, self.system, self.train_names)

    # ------------------------------------------------------------------ setup
    def setup(self) -> None:
        t0 = time.perf_counter()
        self.prepare()
        self.start_roles()
        self.timings["setup_s"] = time.perf_counter() - t0

    def prepare(self) -> None:
        """Scene, system, and the cost profile the plan will use (calibrated here unless told otherwise)."""
        from radiant.data import load_scene
        from radiant.data.images import ImageLoader
        from radiant.plan import load_system

        cfg = self.cfg
        self.scene = load_scene(cfg.scene)
        self.system = load_system(cfg.system)
        self.loader = ImageLoader(self.scene, cfg.downscale)  # the experimenter's: test views only
        self.up = np.asarray(self.scene.up, dtype=np.float64)
        self.train_names = [c.name for c in self.scene.train_cameras]
        self.check_inputs()
        # a system too small for the scene is refused before the calibration, and again on the
        # calibrated model sizes where a class has a max_gaussians cap (radiant.plan.check_system_capacity)
        check_system_capacity(self.system, len(self.train_names), memory_caps=False)
        self.runner.check_placement(self.system)  # a cluster that cannot host a role: before the calibration
        self.train_xy = self.scene.ground_xy(self.scene.train_cameras)
        t_cal = time.perf_counter()
        self.system, self.profile_choice = self.calibrate(self.system)
        self.timings["calibrate_s"] = time.perf_counter() - t_cal
        check_system_capacity(self.system, len(self.train_names))
        self.device_specs = {d.name: (e.name, d) for e in self.system.edges for d in e.devices}
        unknown = sorted(set(cfg.image_roots) - set(self.device_specs))
        if unknown:
            raise ValueError(f"image folders given for unknown device(s) {unknown} (system {self.system.source})")
        for f in cfg.faults:
            names = self.device_specs if f.role == "device" else {e.name for e in self.system.edges}
            if f.name not in names:
                raise ValueError(f"--inject-fault: no {f.role} named {f.name!r} in {self.system.source}")

    def check_inputs(self) -> None:
        """Refuse, before any work, what the run could not use (``runtime.inputs``)."""
        check_run_inputs(self.cfg, self.scene, self.loader, self.train_names, test_views=self.scores_test_views)

    def start_roles(self) -> None:
        """Build every role on the runner, with the transport between them."""
        cfg = self.cfg
        nodes = {"cloud": "cloud", **{e.name: "edge" for e in self.system.edges},
                 **{d: "device" for d in self.device_specs}}
        links = {(e.name, "cloud"): Link(e.uplink) for e in self.system.edges}
        links.update({(d.name, e.name): Link(d.uplink) for e in self.system.edges for d in e.devices})
        self.nodes, self.links = nodes, links
        s = self.settings
        self.log(settings_line(s.device_settings()))
        self.runner.start(s.role_setup(cfg.edge_mode, s.cloud_mode(), s.edge_epochs(), s.cloud_epochs()),
                          Transport(nodes, links))
        self.transport = self.runner.transport

    def calibrate(self, system: System) -> tuple[System, ProfileChoice]:
        """The system on the cost profile ``cfg.profile`` names (``runtime.calibration``)."""
        from radiant.runtime.calibration import resolve_profile
        from radiant.runtime.calibration_job import run_calibration

        job, counts, lanes = run_calibration(self.cfg, self.scene, system, self.train_names, self.loader,
                                             self.train_xy)
        return resolve_profile(self.cfg.profile, system, job, cache=self.cfg.profile_cache, counts=counts,
                               lanes=lanes, log=self.log, recalibrate=self.cfg.recalibrate)

    # ------------------------------------------------------------------- plan
    def plan(self) -> dict[str, Any]:
        """Cloud plans regions with the edges' answers; edges split their regions over devices.
        Returns (and keeps) the plan.json document."""
        from radiant.plan.planner import Plan

        t0 = time.perf_counter()
        r = self.runner
        rp: RegionPlan = r.plan(self.train_xy)
        self.region_plan = rp
        cams = [self.scene.camera(n) for n in self.train_names]
        assignments = r.get(r.call("cloud", "assignments", cams, self.train_xy))
        self.splits: dict[str, EdgeSplit] = {}
        index = {n: i for i, n in enumerate(self.train_names)}
        edge_plans = []
        for a in assignments:
            split: EdgeSplit = r.get(r.call(a.edge, "assign", r.send("cloud", a.edge, a)))
            self.splits[a.edge] = split
            # plan.json is the operator's record: the edges' device splits, in scene camera indices
            glob = np.array([index[c.name] for c in a.cameras], dtype=np.int64)
            ep = split.plan
            from radiant.plan.edge import DevicePlan, EdgePlan

            edge_plans.append(EdgePlan(ep.edge, glob[ep.cameras], ep.times,
                                       [DevicePlan(d.device, glob[d.cameras], d.times) for d in ep.devices]))
        self.tasks = {t.device: t for s in self.splits.values() for t in s.tasks}
        self.plan_obj = Plan(rp.planner, rp.edge_xy, list(rp.regions), edge_plans, list(rp.imbalance),
                             rp.cloud_aggregate, rp.bounds, rp.step, rp.iterations, rp.converged, rp.start_times)
        self.plan_json = self.plan_obj.to_json(self.train_names)
        self.plan_json["scene"] = str(Path(self.cfg.scene).resolve())  # where `radiant view RUNDIR` finds the cameras
        self.plan_json["system"] = str(Path(self.cfg.system).resolve())  # what `radiant run --resume RUNDIR` runs
        self.timings["plan_s"] = time.perf_counter() - t0
        how = ("no ARP: the even split" if rp.planner == "even" else f"after {rp.iterations} ARP iterations"
               f"{'' if rp.converged else ' (the best plan seen; short of its threshold)'}")
        nr, nd = len(rp.regions), len(self.tasks)
        self.log(f"plan ({rp.planner}): {counted(nr, 'region')}, {counted(nd, 'device')}, "
                 f"predicted imbalance {self.plan_obj.final_imbalance:.3f} ({how}), predicted latency "
                 f"{rp.predicted_latency:.1f} s")
        self.note_idle_faults()
        return self.plan_json

    def note_idle_faults(self) -> None:
        """Say where an ``--inject-fault`` on a device will not fire: its step is past the device's last
        (the plan sets its images, so its steps), or the device got no camera. (An edge's aggregation
        steps depend on its stopping rule: not known here.)"""
        for f in self.cfg.faults:
            if f.role != "device":
                continue
            task = self.tasks.get(f.name)
            if task is None or not task.cameras:
                self.log(f"--inject-fault device:{f.name}:step={f.step} will not fire: the plan gives the device "
                         "no camera")
                continue
            steps = self.settings.train_config(len(task.cameras)).schedule().total
            if f.step >= steps:
                self.log(f"--inject-fault device:{f.name}:step={f.step} will not fire: the device trains "
                         f"{steps} steps (0..{steps - 1})")

    def write_plan(self, out: Path) -> None:
        write_json(out / "plan.json", self.plan_json)
        try:
            from radiant.plan.figures import plot_convergence, plot_plan

            plot_plan(self.plan_obj, self.train_xy, out / "plan.png")
            if self.cfg.planner == "radiant":
                plot_convergence(self.plan_obj, out / "convergence.png", self.system.arp.threshold)
        except Exception as exc:  # a figure must never lose a run
            self.log(f"plan figures not written: {exc}")

    def write_plan_figure(self, out: Path, latency: dict[str, Any]) -> None:
        """plan.png again, with each region's emulated time beside its predicted one."""
        try:
            from radiant.plan.figures import plot_plan

            plot_plan(self.plan_obj, self.train_xy, out / "plan.png", latency["regions"]["emulated_s"],
                      latency["end_to_end"]["emulated_s"])
        except Exception as exc:  # a figure must never lose a run
            self.log(f"plan figure not written: {exc}")

    # --------------------------------------------------------- devices, fusion
    def train_devices(self) -> dict[str, Handle]:
        """Start every device on its task (the edge hands it over through the transport)."""
        r = self.runner
        for name, task in self.tasks.items():
            edge, spec = self.device_specs[name]
            n = len(task.cameras)
            self.log(f"device {name} ({spec.cls.name}, edge {edge}): {n} image{'' if n == 1 else 's'}")
            self.device_handles[name] = r.call(name, "run", r.send(edge, name, task))
        return self.device_handles

    def schedule_fusion(self, device_handles: dict[str, Handle]) -> tuple[dict[str, Handle], Handle]:
        """Each edge receives its devices' models and fuses; the cloud receives the edges' models
        and fuses. Returns the handles of the edges' and the cloud's results."""
        r = self.runner
        edge_handles: dict[str, Handle] = {}
        # the receiving calls' outcomes are read in collect: one whose input failed (a device skipped
        # past its retries) is an error Ray prints as "Unhandled error" with a traceback if never read
        self.receipts = []
        for e in self.system.edges:
            for d in e.devices:
                if d.name in device_handles:
                    self.receipts.append(r.call(e.name, "receive", r.send(d.name, e.name, device_handles[d.name])))
            edge_handles[e.name] = r.call(e.name, "fuse")
            self.receipts.append(r.call("cloud", "receive", r.send(e.name, "cloud", edge_handles[e.name])))
        return edge_handles, r.call("cloud", "fuse")

    def _injected(self, role: str, name: str) -> str:
        """A note naming the ``--inject-fault`` that killed ``role`` ``name``, where one was asked for
        (its death reads as any other: the hook ends the process as a crash would)."""
        asked = [f for f in self.cfg.faults if f.role == role and f.name == name]
        return "".join(f" (the fault injected with --inject-fault {f.role}:{f.name}:step={f.step})" for f in asked)

    def collect(self, device_handles: dict[str, Handle], edge_handles: dict[str, Handle], cloud: Handle) -> FusionOutcome:
        """Wait for the global model; what the transport delivered is the outcome."""
        r = self.runner
        failed: dict[str, str] = {}
        if self.cfg.on_device_failure == "fail":
            for name, h in device_handles.items():
                err = r.error(h)
                if err is not None:
                    r.cancel_all()
                    retried = f" {self.cfg.retries_text()}" if self.cfg.executor == "ray" else ""
                    raise RunFailure(f"device {name} failed{retried}: {err}{self._injected('device', name)}; "
                                     f"{self._kept()}") from None
        try:
            cloud_result: CloudResult = r.get(cloud)
        except RuntimeError as exc:  # the cloud's failure often follows from its edges': say theirs
            edge_errors = {n: err for n, h in edge_handles.items() if (err := r.error(h)) is not None}
            edges_said = "; failed edges: " + "; ".join(f"{n}: {err}{self._injected('edge', n)}"
                                                         for n, err in edge_errors.items()) if edge_errors else ""
            raise RunFailure(f"{exc}{edges_said}; {self._kept()}") from None
        r.flush()
        for h in self.receipts:
            r.error(h)  # read, so that a failed one is not reported again by Ray (schedule_fusion)
        devices: dict[str, DeviceResult] = {}
        for name in device_handles:
            edge = self.device_specs[name][0]
            res = r.delivered(name, edge)
            if res is None:
                failed[name] = (r.error(device_handles[name]) or "no result") + self._injected("device", name)
            else:
                devices[name] = res  # type: ignore[assignment]
        edges = {}
        for e in self.system.edges:
            res = r.delivered(e.name, "cloud")
            if res is None:
                failed[e.name] = (r.error(edge_handles[e.name]) or "no result") + self._injected("edge", e.name)
            else:
                edges[e.name] = res
        for name, why in failed.items():
            msg = f"{name} failed and is missing from the global model: {why}"
            self.log(msg)
            if msg not in self.notes:
                self.notes.append(msg)
        return FusionOutcome(edges, cloud_result, r.transport, devices, failed)  # type: ignore[arg-type]

    def clear_results(self, out: Path) -> None:
        """Remove the earlier run's top-level results from ``out`` (``store.clear_run_results``), saying which,
        and saying first when that run's devices trained otherwise (its latency.json ``device_training``):
        its kept devices then train again, and its results are replaced by another run's."""
        before = recorded_device_settings(out / "latency.json")
        differ = device_settings_changes(before, self.settings.device_settings()) if before is not None else []
        if differ:
            self.log(f"{out}: the run kept there trained its devices otherwise ({', '.join(differ)}): they "
                     "train again with this run's settings (give that run's options to continue it instead)")
        stale = clear_run_results(out, RESULT_FILES)
        if stale:
            self.log(f"{out}: replaced the results of the run there before ({', '.join(stale)})")

    def _kept(self) -> str:
        return (f"the work finished so far is kept in {self.cfg.out}: the same command again continues it "
                f"once the cause is fixed")

    def fuse(self, edge_mode: FusionMode, cloud_mode: FusionMode, edge_epochs: int, cloud_epochs: int) -> FusionOutcome:
        """The trained devices' models fused again another way, by fresh edge and cloud roles."""
        r = self.runner
        transport = Transport(self.nodes, self.links)
        setup = self.settings.role_setup(edge_mode, cloud_mode, edge_epochs, cloud_epochs, workdirs=False)
        r.restart_fusion(setup, transport, self.region_plan, self._assignments())
        edge_h, cloud_h = self.schedule_fusion(self.device_handles)
        return self.collect(self.device_handles, edge_h, cloud_h)

    def _assignments(self) -> dict[str, RegionAssignment]:
        cams = [self.scene.camera(n) for n in self.train_names]
        return {a.edge: a for a in self.runner.get(self.runner.call("cloud", "assignments", cams, self.train_xy))}

    # ------------------------------------------------------------- evaluation
    def evaluator(self) -> Evaluator:
        if not hasattr(self, "_evaluator"):
            test = self.scene.test_cameras
            if not test:
                raise ValueError(f"{self.cfg.scene}: the scene has no test views to evaluate on")
            names = [c.name for c in test]
            rp = self.region_plan
            regions = dict(zip(rp.edge_names, rp.regions, strict=True))
            self._evaluator = Evaluator([self.loader.camera(n) for n in names], [self.loader.load(n) for n in names],
                                        regions, self.up, self.scene.points,
                                        background=self.settings.background(),
                                        backend=self.cfg.backend, with_lpips=self.cfg.with_lpips)
        return self._evaluator

    def evaluate(self, model: GaussianModel) -> dict[str, Any]:
        return self.evaluator().evaluate(model)

    # ---------------------------------------------------------------- latency
    def latency(self, outcome: FusionOutcome, include_planning: bool = True) -> dict[str, Any]:
        """latency.json for a fusion outcome (``runtime.latency``)."""
        from radiant.runtime.latency import latency_document

        return latency_document(self, outcome, include_planning)

    def device_progress(self, out: Path, every_s: float = 30.0) -> DeviceProgress | None:
        """A running :class:`~radiant.runtime.progress.DeviceProgress` over the devices given images,
        or None: with ``--no-progress``, or where the devices' folders are on other machines."""
        if not self.cfg.progress or (self.cfg.executor == "ray" and self.cfg.address is not None):
            return None
        folders = {n: out / "devices" / n for n, t in self.tasks.items() if t.cameras}
        if not folders:
            return None
        return DeviceProgress(folders, self.log, lambda: finished_devices(folders), every_s).start()

    # -------------------------------------------------------------------- run
    def run(self) -> dict[str, Any]:
        """The whole pipeline; writes plan.json, latency.json, metrics.json, global.ply, report.md."""
        from radiant.gaussians.ply import save_ply
        from radiant.runtime.report import write_run_report

        out = Path(self.cfg.out)
        t_start = time.perf_counter()
        try:
            self.setup()  # (first: a run refused for its inputs leaves no folder behind)
            out.mkdir(parents=True, exist_ok=True)
            self.clear_results(out)
            self.plan()
            self.write_plan(out)
            t0 = time.perf_counter()
            progress = self.device_progress(out)
            try:
                dev = self.train_devices()
                edge_h, cloud_h = self.schedule_fusion(dev)
                outcome = self.collect(dev, edge_h, cloud_h)
            finally:
                if progress is not None:
                    progress.stop()
            self.timings["devices_and_fusion_s"] = time.perf_counter() - t0
        except BaseException:
            self.runner.cancel_all()
            raise
        for name, r in outcome.device_results.items():
            if r.reused:
                self.reused.append(name)
                self.log(f"device {name}: reused its finished result ({len(r.model)} Gaussians)")
            elif r.resumed_from_step:
                self.log(f"device {name}: resumed from its checkpoint at step {r.resumed_from_step}")
            if r.message and r.message not in self.notes:
                self.log(r.message)
                self.notes.append(r.message)
        model = outcome.model
        save_ply(model, out / "global.ply")
        save_edge_models(outcome, out)
        t0 = time.perf_counter()
        metrics = self.evaluate(model)
        self.timings["evaluate_s"] = time.perf_counter() - t0
        metrics["notes"] = list(self.notes)
        metrics["reused_devices"] = list(self.reused)
        write_json(out / "metrics.json", metrics)
        self.timings["total_s"] = time.perf_counter() - t_start
        latency = self.latency(outcome)
        write_json(out / "latency.json", latency)
        self.write_plan_figure(out, latency)
        self.outcome = outcome
        write_run_report(out, self, outcome, metrics, latency)
        for role, node in sorted(latency["nodes"].items()):
            self.log(f"{role}: ran on node {node}")
        boundary = metrics["boundary"]
        on_boundary = (f"{boundary['psnr']:.2f} dB on {boundary['n_views']} boundary views"
                       if boundary["psnr"] is not None and boundary["n_views"] else "no boundary views")
        self.log(f"PSNR {metrics['overall']['psnr']:.2f} dB overall, {on_boundary}; emulated end-to-end "
                 f"{latency['end_to_end']['emulated_s']:.1f} s; wrote {out}")
        return {"metrics": metrics, "latency": latency, "plan": self.plan_json}
