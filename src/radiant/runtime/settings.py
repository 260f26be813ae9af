"""What each role of a run is given: the settings a run's configuration derives on its scene and its
system (device training, SfM, fusion, threads, epochs, checkpoints) and every role's constructor
arguments. The log, latency.json and report.md state the device training settings (issue 17:
``radiant run`` and the experiments train every device the same way and say how)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from radiant.aggregate.retrain import AggregateConfig
from radiant.aggregate.strategy import FusionMode
from radiant.data.scene import Scene
from radiant.plan.system import System
from radiant.runtime.config import RunConfig, short_schedule
from radiant.runtime.roles import CloudConfig, DeviceConfig, EdgeConfig
from radiant.runtime.runner import RoleSetup

if TYPE_CHECKING:
    from radiant.train import TrainConfig


def role_threads(cfg: RunConfig) -> int | None:
    """Threads per role: as asked; under Ray one per device by default (devices share the cores)."""
    if cfg.num_threads is not None:
        return cfg.num_threads
    return 1 if cfg.executor == "ray" else None


@dataclass(frozen=True)
class RoleSettings:
    """What the configuration ``cfg`` gives each role on ``scene`` and ``system``; ``train_names`` are
    the cameras the devices train on."""

    cfg: RunConfig
    scene: Scene
    system: System
    train_names: Sequence[str]

    def cloud_mode(self) -> FusionMode:
        if self.cfg.cloud_mode is not None:
            return self.cfg.cloud_mode
        return self.system.cloud.fusion  # type: ignore[return-value]  # validated by load_system

    def edge_epochs(self) -> int:
        if self.cfg.edge_epochs is not None:
            return self.cfg.edge_epochs
        return 10 if self.cfg.epochs is None else self.cfg.epochs

    def cloud_epochs(self) -> int:
        if self.cfg.cloud_epochs is not None:
            return self.cfg.cloud_epochs
        return self.system.cloud.epochs if self.cfg.epochs is None else self.cfg.epochs

    def threads(self) -> int | None:
        """Threads per role (:func:`role_threads`)."""
        return role_threads(self.cfg)

    def background(self) -> tuple[float, float, float]:
        bg = self.scene.background
        return (float(bg[0]), float(bg[1]), float(bg[2]))

    def up(self) -> tuple[float, float, float]:
        up = self.scene.up
        return (float(up[0]), float(up[1]), float(up[2]))

    def aggregation(self, epochs: int, *, tier: Literal["edge", "cloud"] = "edge") -> AggregateConfig:
        """The fusion settings of an edge or of the cloud. The cloud fuses once every edge is done, when
        no device still trains, so unless threads are asked it computes on all its node's cores (under
        Ray too, where devices and edges take one each)."""
        threads = self.cfg.num_threads if tier == "cloud" else self.threads()
        kw: dict[str, Any] = dict(epochs=epochs, optimise=self.cfg.optimise, background=self.background(),
                                  backend=self.cfg.backend, seed=self.cfg.seed, num_threads=threads,
                                  adam=self.cfg.fusion_adam)
        return AggregateConfig.paper_defaults(**kw) if self.cfg.aggregation == "paper" else AggregateConfig(**kw)

    def train_config(self, k: int | None = None) -> TrainConfig:
        """The devices' TrainConfig; with ``k``, that of a device given k images (the step rule)."""
        from radiant.train import TrainConfig
        from radiant.train.config import DEVICE_DENSIFICATION

        cfg = self.cfg
        kw: dict[str, Any] = dict(iters=cfg.iters, steps_scaler=cfg.steps_scaler, seed=cfg.seed, backend=cfg.backend,
                                  num_threads=self.threads(), background=self.background(), **DEVICE_DENSIFICATION)
        if cfg.schedule == "short":
            kw.update(short_schedule(cfg.iters, cfg.steps_scaler))
        elif cfg.schedule != "paper":
            raise ValueError(f"unknown training schedule {cfg.schedule!r} (paper or short)")
        kw.update(cfg.train_overrides)
        if k is not None:
            kw.update(cfg.step_rule_of().schedule_fields(k, cfg.steps_scaler))
        return TrainConfig(**kw)

    def sfm_options(self) -> dict[str, Any]:
        return {"matcher": self.cfg.matcher, "seed": self.cfg.seed, "num_threads": self.threads(),
                "max_image_size": self.cfg.sfm_max_size, "fallback_points_per_image": self.cfg.sfm_fallback_per_image,
                **self.cfg.sfm_overrides}

    def mean_share(self) -> int:
        """The training images of a mean device."""
        n_devices = sum(len(e.devices) for e in self.system.edges)
        return max(1, round(len(self.train_names) / max(n_devices, 1)))

    def checkpoint_every(self) -> int:
        if self.cfg.checkpoint_every is not None:
            return self.cfg.checkpoint_every
        return max(1, self.train_config(self.mean_share()).schedule().total // 10)  # a mean device's steps

    def device_settings(self) -> dict[str, Any]:
        """What every device trains with: step rule and schedule (with the step counts of a mean device
        share), densification criterion and threshold, image size, overrides."""
        cfg = self.cfg
        share = self.mean_share()
        tc = self.train_config(share)
        s = tc.schedule()
        return {"step_rule": cfg.step_rule, "steps_per_image": cfg.steps_per_image, "iters": cfg.iters,
                "steps_scaler": cfg.steps_scaler, "schedule": cfg.schedule, "mean_share_images": share,
                "mean_share_steps": s.total, "densify_from_to_every": [s.densify_start, s.densify_stop, s.densify_every],
                "absgrad": tc.absgrad, "grow_grad2d": tc.grow_grad2d, "prune_opa": tc.prune_opa,
                "downscale": cfg.downscale, "overrides": dict(cfg.train_overrides)}

    def role_setup(self, edge_mode: FusionMode, cloud_mode: FusionMode, edge_epochs: int, cloud_epochs: int,
                   workdirs: bool = True) -> RoleSetup:
        """Every role's constructor arguments (nothing else reaches a role but messages)."""
        cfg = self.cfg
        out = Path(cfg.out).resolve()
        up = self.up()
        faults = {(f.role, f.name): f.step for f in cfg.faults}
        tc = self.train_config()
        identity = {"scene": str(Path(cfg.scene).resolve())}
        devices = {}
        for e in self.system.edges:
            for d in e.devices:
                root = Path(cfg.image_roots.get(d.name, self.scene.image_dir))
                devices[d.name] = DeviceConfig(
                    d.name, e.name, root, tc, cfg.downscale, self.background(), self.sfm_options(),
                    out / "devices" / d.name if workdirs else None, self.checkpoint_every(), identity,
                    faults.get(("device", d.name)), cfg.step_rule_of())
        allocator: Literal["rtp", "even"] = "rtp" if cfg.planner == "radiant" else "even"
        edges = {e.name: EdgeConfig(e, up, allocator, edge_mode, self.aggregation(edge_epochs),
                                    out / "edges" / e.name if workdirs else None, faults.get(("edge", e.name)))
                 for e in self.system.edges}
        cloud = CloudConfig(self.system, up, cfg.planner, cloud_mode, self.aggregation(cloud_epochs, tier="cloud"),
                            cfg.seed, out / "cloud" if workdirs else None)
        return RoleSetup(devices, edges, cloud)


def settings_line(d: dict[str, Any]) -> str:
    """One log line of :meth:`RoleSettings.device_settings`."""
    start, stop, every = d["densify_from_to_every"]
    steps = d["mean_share_steps"]
    # the paper schedule densifies from a fixed step: a short run never gets there
    none = f" (none within the mean share's {steps} steps: --schedule short scales them)" if steps <= start else ""
    return (f"device training ({d['step_rule']} step rule): {steps} steps for a mean share of "
            f"{d['mean_share_images']} images, schedule {d['schedule']}, densify steps {start}-{stop} every {every}"
            f"{none}, absgrad {d['absgrad']}, grow_grad2d {d['grow_grad2d']}")


#: The device settings whose difference changes what a device trains into (``device_settings``).
COMPARED_DEVICE_SETTINGS = ("step_rule", "steps_per_image", "iters", "steps_scaler", "schedule", "absgrad",
                            "grow_grad2d", "downscale", "overrides")


def device_settings_changes(before: Mapping[str, Any], now: Mapping[str, Any]) -> list[str]:
    """``"key before -> now"`` for each of :data:`COMPARED_DEVICE_SETTINGS` in which ``now`` differs
    from ``before`` (two ``device_settings`` records, e.g. an earlier run's latency.json
    ``device_training``); under the same step rule the step count it does not read is no difference
    (``iters`` under per_image, ``steps_per_image`` under fixed)."""
    unused = {"per_image": "iters", "fixed": "steps_per_image"}.get(str(now.get("step_rule"))) \
        if before.get("step_rule") == now.get("step_rule") else None
    return [f"{k} {before[k]!r} -> {now.get(k)!r}" for k in COMPARED_DEVICE_SETTINGS
            if k != unused and k in before and before[k] != now.get(k)]


def recorded_device_settings(latency_json: Path) -> dict[str, Any] | None:
    """The ``device_training`` record of a run's latency.json, or None (no file, or none in it)."""
    try:
        doc = json.loads(latency_json.read_text()) if latency_json.is_file() else None
    except (OSError, ValueError):
        return None
    record = doc.get("device_training") if isinstance(doc, dict) else None
    return record if isinstance(record, dict) else None
