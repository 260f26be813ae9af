"""Every method of the paper's comparison on one system, each a real run, each kept for reruns.

Layout under ``OUT/runs/SYSTEM/``: ``radiant/`` and ``even/`` are run folders of the hierarchy
(plan.json, plan.png, convergence.png, latency.json, devices/ ...); ``merge-camera/``,
``merge-footprint/`` and ``aggregate-E/`` are the radiant run's device models fused another way;
``fed3dgs/`` is the even run's device models uploaded straight to the cloud and fused there one
after another. Each holds ``result.json`` (``experiments.kept``) and ``global.ply``.

Every model of a system is scored by one evaluator: the radiant run's, whose regions define the
boundary views, so all rows of a system are compared on the same views.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

from radiant.errors import RunFailure
from radiant.experiments.baselines.fed3dgs import Fed3DGSConfig
from radiant.experiments.columns import privacy_of, scalability_of
from radiant.experiments.kept import RESULT, keep, load_kept, stage_key, system_identity
from radiant.experiments.scale import ExperimentSettings, Planner
from radiant.runtime.pipeline import FusionOutcome, Pipeline
from radiant.runtime.store import write_json

Log = Callable[[str], None]
FOOTPRINT_MERGE = "merge-footprint"


class MissingStrategy(RuntimeError):
    """A fusion strategy a baseline needs is not in ``radiant.aggregate.strategy``."""


def require_fusion_mode(mode: str) -> None:
    from radiant.aggregate.strategy import FUSION_MODES

    if mode not in FUSION_MODES:
        raise MissingStrategy(f"fusion strategy {mode!r} is not in radiant.aggregate.strategy (it knows "
                              f"{', '.join(FUSION_MODES)}); the footprint merge lands with issue 17, and until "
                              "then this baseline cannot run")


def summary(metrics: dict) -> dict[str, Any]:
    """The figures of one evaluation that the tables use."""
    o, b, i = metrics["overall"], metrics["boundary"], metrics["interior"]
    return {"psnr": o["psnr"], "ssim": o["ssim"], "lpips": o["lpips"], "lpips_reason": o.get("lpips_reason"),
            "boundary_psnr": b["psnr"], "boundary_ssim": b["ssim"], "boundary_views": b["n_views"],
            "interior_psnr": i["psnr"], "test_views": o["n_views"], "gaussians": int(metrics["gaussians"]),
            "views": [{"name": v["name"], "psnr": v["psnr"], "boundary": v["boundary"]} for v in metrics["views"]]}


def _times(latency: dict) -> dict[str, float | None]:
    e = latency["end_to_end"]
    return {"predicted_s": e.get("predicted_s"), "emulated_s": e.get("emulated_s"), "host_s": e.get("host_s")}


class SystemRuns:
    """The runs of one system (module docstring); each method's ``result.json`` on demand."""

    def __init__(self, settings: ExperimentSettings, system: str, log: Log) -> None:
        from radiant.plan.system import resolve_system_path

        self.settings = settings
        self.system = system
        self.system_path = resolve_system_path(system)
        self.name = Path(system).stem
        self.dir = Path(settings.out) / "runs" / self.name
        self.log = log
        self._ex: dict[str, Pipeline] = {}
        self._sources: dict[str, str] = {}
        self.stages: dict[str, str] = {}
        """method -> "reused" (a kept result read back) or "ran" (computed by this invocation)."""
        self._base = {**settings.identity(), **system_identity(self.system_path)}

    # ------------------------------------------------------------ executors
    def executor(self, planner: Planner, *, trained: bool = True) -> Pipeline:
        """The run of ``planner`` set up and planned; with ``trained``, its devices trained too
        (kept devices are reused)."""
        if planner not in self._ex:
            from radiant.runtime.executor import LocalExecutor

            out = self.dir / planner
            new = LocalExecutor(self.settings.run_config(self.system, planner, out), self.log)
            new.setup()
            new.plan()
            self._ex[planner] = new
        ex = self._ex[planner]
        if trained and not ex.device_handles:
            ex.train_devices()
        return ex

    def evaluate(self, model: Any) -> dict:
        """Scores on the system's test views, boundary views by the radiant plan (no device needs training)."""
        return self.executor("radiant", trained=False).evaluate(model)

    def key(self, method: str, **extra: Any) -> str:
        return stage_key(method=method, **self._base, **extra)

    def source(self, planner: Planner) -> str:
        """The identity of the ``planner`` run whose device models a derived stage fuses (a merge,
        another epoch count, the Fed3DGS-style update): the digest of its kept result, so a derived
        stage kept from other device models (that run redone on another plan) is not reused. Read
        once per planner: its kept result does not change after this object has run or found it."""
        if planner not in self._sources:
            self.hierarchy(planner)
            self._sources[planner] = hashlib.sha256((self.dir / planner / RESULT).read_bytes()).hexdigest()[:24]
        return self._sources[planner]

    def _stage(self, method: str, key: str, make: Callable[[Path], dict]) -> dict:
        d = self.dir / method
        kept = load_kept(d, key)
        if kept is not None:
            self.log(f"{self.name} {method}: reusing the finished run in {d}")
            self.stages.setdefault(method, "reused")
            return kept
        self.log(f"{self.name} {method}: running")
        self.stages[method] = "ran"
        return keep(d, key, make(d))

    def _row(self, method: str, metrics: dict, latency: dict, model: Any, d: Path, **extra: Any) -> dict:
        from radiant.gaussians.ply import save_ply

        d.mkdir(parents=True, exist_ok=True)
        save_ply(model, d / "global.ply")
        write_json(d / "metrics.json", metrics)
        write_json(d / "latency.json", latency)
        scal, why = scalability_of("radiant" if method.startswith("aggregate-") else method)  # the sweep's runs
        audit = latency["privacy"]
        return {"method": method, "system": self.name, **summary(metrics), **_times(latency),
                "privacy": privacy_of(audit), "privacy_violations": len(audit.get("violations", [])),
                "privacy_example": (audit.get("violations") or [None])[0],
                "scalability": scal, "scalability_reason": why, "model": str(d / "global.ply"),
                "latency_file": str(d / "latency.json"), **extra}

    # -------------------------------------------------------------- methods
    def hierarchy(self, planner: Planner) -> dict:
        """``radiant`` (ARP + RTP, aggregate at edges and cloud) or ``even`` (the even split)."""
        def make(d: Path) -> dict:
            ex = self.executor(planner)
            dev = ex.device_handles
            edge_h, cloud_h = ex.schedule_fusion(dev)
            failed = {e: err for e, h in edge_h.items() if (err := ex.runner.error(h)) is not None}
            if failed:  # the cloud would only say it got nothing: say why
                raise RunFailure(f"{self.name} {planner}: edge fusion failed: "
                                   + "; ".join(f"{e}: {err}" for e, err in failed.items()))
            outcome = ex.collect(dev, edge_h, cloud_h)
            latency = ex.latency(outcome)
            ex.write_plan(d)  # plan.json, convergence.png; plan.png again with each region's emulated time:
            ex.write_plan_figure(d, latency)
            plan = ex.plan_json
            return self._row(planner, self.evaluate(outcome.model), latency, outcome.model, d,
                             epochs=self.settings.scale.epochs, imbalance=list(plan.get("imbalance", [])),
                             regions=latency["regions"], plan_file=str(d / "plan.json"),
                             plan_figure=str(d / "plan.png"), device_steps=_device_steps(latency))

        return self._stage(planner, self.key(planner), make)

    def fused_again(self, method: str, cloud_mode: str, edge_mode: str, epochs: int) -> dict:
        """The radiant run's device models fused another way (a merge, or another epoch count)."""
        def make(d: Path) -> dict:
            ex = self.executor("radiant")
            from radiant.aggregate.strategy import FusionMode

            o: FusionOutcome = ex.fuse(cast(FusionMode, edge_mode), cast(FusionMode, cloud_mode), epochs,
                                       epochs).whole(f"{self.name} {method}")
            latency = ex.latency(o)
            return self._row(method, self.evaluate(o.model), latency, o.model, d, epochs=epochs,
                             fusion_host_s=sum(e.aggregate_s for e in o.edge_results.values()) + o.cloud.aggregate_s)

        key = self.key(method, edge=edge_mode, cloud=cloud_mode, epochs=epochs, devices=self.source("radiant"))
        return self._stage(method, key, make)

    def merge_camera(self) -> dict:
        """Merge by the regions' camera-position boundaries (RTP strips at edges, ARP regions at the cloud)."""
        return self.fused_again("merge-camera", "merge", "merge", 0)

    def merge_footprint(self) -> dict:
        """Merge by what the cameras see: each Gaussian kept by the part whose cameras' footprints are nearest."""
        require_fusion_mode(FOOTPRINT_MERGE)
        return self.fused_again(FOOTPRINT_MERGE, FOOTPRINT_MERGE, FOOTPRINT_MERGE, 0)

    def aggregate_epochs(self, epochs: int) -> dict:
        """Aggregate at edges and cloud with ``epochs`` (the radiant run itself at the scale's count)."""
        if epochs == self.settings.scale.epochs:
            return self.hierarchy("radiant")
        return self.fused_again(f"aggregate-{epochs}", "aggregate", "aggregate", epochs)

    def fed3dgs_config(self) -> Fed3DGSConfig:
        from radiant.data import load_scene

        s = self.settings
        bg = tuple(float(x) for x in load_scene(s.scene).background)
        return Fed3DGSConfig(epochs=s.scale.epochs, background=bg, seed=s.seed,  # type: ignore[arg-type]
                             backend=s.backend, num_threads=s.num_threads)

    def fed3dgs(self) -> dict:
        """The even run's device models uploaded to the cloud and fused there one after another."""
        cfg = self.fed3dgs_config()

        def make(d: Path) -> dict:
            from radiant.experiments.baselines.fed3dgs_pipeline import run_fed3dgs

            even = self.hierarchy("even")  # its device latencies (and its devices, trained once)
            ex = self.executor("even")
            devices = _read_json(Path(even["latency_file"]))["devices"]
            out = run_fed3dgs(ex, devices, cfg)
            return self._row("fed3dgs", self.evaluate(out.model), out.latency, out.model, d,
                             updates=len(out.latency["updates"]), order=out.latency["order"])

        # the threads are not part of what is kept, as in every other stage's key (identity()): a
        # paper run's lanes (one thread each) and a later `quality` (all cores) share the result
        kept = {k: v for k, v in cfg.__dict__.items() if k != "num_threads"}
        return self._stage("fed3dgs", self.key("fed3dgs", config=kept, devices=self.source("even")), make)

    def method(self, method: str) -> dict:
        """The row of one of the system's methods (radiant, even, fed3dgs, merge-camera, merge-footprint)."""
        if method in ("radiant", "even"):
            return self.hierarchy(cast(Planner, method))
        makers = {"fed3dgs": self.fed3dgs, "merge-camera": self.merge_camera, FOOTPRINT_MERGE: self.merge_footprint}
        if method not in makers:
            raise ValueError(f"unknown method {method!r}")
        return makers[method]()

    def methods(self, methods: Sequence[str]) -> tuple[list[dict], list[dict]]:
        """The rows of ``methods`` in order, and those that could not run (``method``, ``system``,
        ``reason``: a fusion strategy this checkout lacks), each logged."""
        rows: list[dict] = []
        missing: list[dict] = []
        for m in methods:
            try:
                rows.append(self.method(m))
            except MissingStrategy as exc:
                self.log(f"{self.name} {m}: NOT RUN: {exc}")
                missing.append({"method": m, "system": self.name, "reason": str(exc)})
        return rows, missing

    def score(self, label: str, model_path: Path, key: str) -> dict:
        """Another model (the centralized baseline's) scored on this system's views."""
        def make(d: Path) -> dict:
            from radiant.gaussians.ply import load_ply

            m = self.evaluate(load_ply(model_path))
            write_json(d / "metrics.json", m)
            return {"system": self.name, **summary(m)}

        return self._stage(f"{label}-scored", self.key(f"{label}-scored", model=key), make)


def _device_steps(latency: dict) -> dict[str, int]:
    return {n: int(d.get("steps", 0)) for n, d in latency["devices"].items()}


def _read_json(path: Path) -> dict:
    import json

    return json.loads(path.read_text())
