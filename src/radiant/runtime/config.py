"""``RunConfig``: every option of a run, with attribute docstrings that are also the CLI help."""

from __future__ import annotations

import ast
import inspect
import textwrap
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Literal

from radiant._threads import threads_problem
from radiant.aggregate.strategy import FusionMode

Executor = Literal["ray", "local"]
OnDeviceFailure = Literal["fail", "skip"]
StepRuleKind = Literal["fixed", "per_image"]


def short_schedule(iters: int, steps_scaler: float) -> dict[str, int]:
    """TrainConfig overrides (counts before scaling) for short CPU runs: densify every 100 actual
    steps from 10 % to 70 % of the run, no opacity reset (a scaled reset every 3000·s steps would
    reset a 1,000-step run six times), SH degree raised every 5 % of the run."""
    return {"densify_start": int(round(0.1 * iters)), "densify_every": max(1, int(round(100 / steps_scaler))),
            "densify_stop": int(round(0.7 * iters)), "opacity_reset_every": 10 * iters,
            "sh_increase_every": max(1, int(round(0.05 * iters)))}


@dataclass(frozen=True)
class StepRule:
    """How many steps a device trains for its number of images (issue 12; figures in docs/decisions.md).

    ``fixed``: ``iters`` steps whatever the count (the paper's 20,000). ``per_image``:
    ``steps_per_image * k`` steps for ``k`` images, so every image gets the same share of the
    optimisation and a device's time grows with what it is given. Both are before
    ``steps_scaler``; with the short schedule the densification points follow the device's own
    step count. ``overrides`` (the run's ``train_overrides``) are applied last."""

    kind: StepRuleKind = "fixed"
    iters: int = 20_000
    steps_per_image: int = 100
    schedule: Literal["paper", "short"] = "paper"
    overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "per_image"):
            raise ValueError(f"unknown step rule {self.kind!r} (fixed or per_image)")
        if self.iters < 0 or self.steps_per_image < 1:
            raise ValueError(f"step rule needs iters >= 0 and steps_per_image >= 1 (got {self.iters}, "
                             f"{self.steps_per_image})")

    def iters_for(self, k: int) -> int:
        """Steps (before scaling) of a device given ``k`` images."""
        return self.iters if self.kind == "fixed" else self.steps_per_image * max(int(k), 1)

    def schedule_fields(self, k: int, steps_scaler: float) -> dict[str, Any]:
        """The TrainConfig fields this rule sets for ``k`` images."""
        n = self.iters_for(k)
        fields: dict[str, Any] = {"iters": n}
        if self.schedule == "short":
            fields.update(short_schedule(n, steps_scaler))
        fields.update(dict(self.overrides))
        return fields


@dataclass(frozen=True)
class Fault:
    """An injected fault: kill ``role`` (``device`` or ``edge``) ``name``'s process once at ``step``."""

    role: Literal["device", "edge"]
    name: str
    step: int

    @classmethod
    def parse(cls, text: str) -> Fault:
        parts = text.split(":")
        if len(parts) != 3 or parts[0] not in ("device", "edge") or not parts[2].startswith("step="):
            raise ValueError(f"--inject-fault {text!r}: expected device:NAME:step=K or edge:NAME:step=K")
        try:
            step = int(parts[2][5:])
        except ValueError:
            raise ValueError(f"--inject-fault {text!r}: step must be an integer") from None
        if step < 0:
            raise ValueError(f"--inject-fault {text!r}: step must be >= 0")
        return cls(parts[0], parts[1], step)  # type: ignore[arg-type]


@dataclass
class RunConfig:
    """Everything a run needs (the ``radiant run`` options)."""

    scene: Path
    """Scene folder (COLMAP, transforms.json or Mega-NeRF layout)."""
    system: Path
    """SYSTEM.yaml, or system1 / system2 for a shipped one."""
    out: Path
    """Run folder RUNDIR."""
    planner: Literal["radiant", "even"] = "radiant"
    """radiant: ARP + RTP; even: Voronoi regions, equal split over each edge's devices."""
    steps_scaler: float = 1.0
    """Multiplies every device training step count (20,000 steps at 1.0)."""
    iters: int = 20_000
    """Device training steps before scaling, under --step-rule fixed."""
    step_rule: StepRuleKind = "fixed"
    """fixed: every device trains --iters steps; per_image: --steps-per-image steps per image it is given (radiant run's default; docs/decisions.md)."""
    steps_per_image: int = 220
    """Device training steps per image before scaling, under --step-rule per_image (220: every device of both shipped systems on the default synthetic scene trains about 2,000 steps or more; docs/decisions.md)."""
    profile: str = "calibrate"
    """Cost profile the plan uses: calibrate (measured on this host for this run's configuration, cached), assumed (the system file's classes), or a profiles.json path."""
    profile_cache: Path | None = None
    """Folder of cached calibrated profiles (default $RADIANT_PROFILE_CACHE, else ~/.cache/radiant/profiles)."""
    profile_counts: tuple[int, ...] = ()
    """Image counts the calibration measures (default: 1/8, 1/4, 1/2 and 3/4 times the mean device share; under the fixed step rule 1/2 and 1 times it)."""
    recalibrate: bool = False
    """With profile calibrate: measure the profile again even where the cache holds one for this configuration and host, and replace it (this host's speed may have moved since: a shared VM's trained 1.4-1.5x slower a day later, docs/plan.md)."""
    epochs: int | None = None
    """Aggregation epochs at edges and cloud (default: 10 at edges, the system file's at the cloud)."""
    edge_epochs: int | None = None
    """Aggregation epochs at the edges only (default: --epochs, else 10)."""
    cloud_epochs: int | None = None
    """Aggregation epochs at the cloud only (default: --epochs, else the system file's cloud.epochs).
    The retraining's rates decay over the epochs given, so fewer cost less and lose little: 4 in
    place of 10 put the cloud at a sixth of the end to end for 0.3 dB (docs/hierarchy.md)."""
    downscale: float = 1.0
    """Load images downscaled by this factor (>= 1)."""
    edge_mode: FusionMode = "aggregate"
    """How edges fuse device models: aggregate, merge (cut to RTP strips) or merge-footprint (each Gaussian from the device whose camera footprints are nearest it)."""
    cloud_mode: FusionMode | None = None
    """How the cloud fuses edge models: aggregate, merge or merge-footprint (default: the system file's cloud.fusion)."""
    optimise: Literal["all", "appearance"] = "all"
    """What aggregation retrains: all parameters, or colours and opacities only."""
    fusion_adam: Literal["dense", "visible"] = "dense"
    """The edges' and the cloud's retraining optimiser: dense, torch's Adam on every Gaussian; visible, only the Gaussians each view saw (gsplat's SelectiveAdam): 0.86-0.89x the cloud's time at ten epochs for 0.01-0.03 dB, but 0.26 dB lost at three (docs/hierarchy.md)."""
    aggregation: Literal["owned", "paper"] = "owned"
    """owned: ownership before retraining, only the overlap retrained (views from both sides), epochs by a stopping rule, compaction (issue 17; --epochs is then the most); paper: plain concatenation retrained on every view for --epochs."""
    seed: int = 0
    """Seed of every random choice of the run."""
    backend: str = "auto"
    """Rasterizer backend of every role: auto, native or torch (the CPU; gsplat trains one model on a
    GPU: radiant train)."""
    matcher: str = "auto"
    """Device SfM pair selection: auto, exhaustive, spatial, sequential."""
    sfm_max_size: int = 1600
    """Device SfM loads its images at up to this many pixels on the long side (never above the original), whatever --downscale training uses."""
    sfm_fallback_per_image: int = 1000
    """Device SfM fallback (too few points triangulated, e.g. a single image): at most this many random points per image, at most 10,000 in all (docs/sfm.md)."""
    num_threads: int | None = None
    """CPU threads per role (torch and the rasterizer); default: 1 per device under Ray, all cores locally."""
    with_lpips: bool = True
    """Score LPIPS (null with the reason where its weights are absent)."""
    schedule: Literal["paper", "short"] = "paper"
    """short (the commands' default): relative to each device's own steps: densify every 100 steps from 10 to 70 %, no opacity reset, an SH degree more every 5 %; paper: every step count of the 3DGS schedule times --steps-scaler, absolute (under the per-image rule a device of fewer than 15,000 steps densifies to its last step and reaches SH degree 3 only after 3,000)."""
    executor: Executor = "local"
    """ray: every role a Ray actor on the node offering its resource; local: all roles in this process, in turn."""
    address: str | None = None
    """Ray cluster to join (ray executor); default: start a local one-node instance."""
    checkpoint_every: int | None = None
    """Device training checkpoint interval in steps (default: a tenth of the run; 0: none)."""
    retries: int = 2
    """How often a role whose process died is restarted (ray executor)."""
    on_device_failure: OnDeviceFailure = "fail"
    """A device that fails past its retries: fail stops the run with an error; skip goes on without it."""
    faults: tuple[Fault, ...] = ()
    """Injected faults (ray executor): device:NAME:step=K, edge:NAME:step=K."""
    image_roots: dict[str, Path] = field(default_factory=dict)
    """Per-device image folders where they differ from the scene's images/ (DEVICE=DIR)."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    sfm_overrides: dict[str, Any] = field(default_factory=dict)
    progress: bool = True
    """While the devices train, a line in the log every 30 s with each one's step (runtime.progress);
    False: none."""

    def retries_text(self) -> str:
        """How far a role's failure went, as the log and the run's error say it: ``past its 2
        retries``, or ``(no retries)`` under ``--retries 0``."""
        return f"past its {self.retries} retries" if self.retries else "(no retries)"

    def step_rule_of(self) -> StepRule:
        """The device step rule of this run."""
        return StepRule(self.step_rule, self.iters, self.steps_per_image, self.schedule,
                        tuple(sorted(self.train_overrides.items())))

    def __post_init__(self) -> None:
        if not self.steps_scaler > 0:
            raise ValueError(f"steps_scaler must be positive, got {self.steps_scaler}")
        for name in ("epochs", "edge_epochs", "cloud_epochs"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if self.executor not in ("ray", "local"):
            raise ValueError(f"unknown executor {self.executor!r} (ray or local)")
        if self.address is not None and self.executor != "ray":  # it was dropped without a word
            raise ValueError(f"--address {self.address}: a Ray cluster to run on, for the Ray executor; "
                             f"--executor {self.executor} runs every role in this process")
        if (why := threads_problem(self.num_threads)) is not None:
            raise ValueError(f"--threads {why}")
        if self.on_device_failure not in ("fail", "skip"):
            raise ValueError(f"on_device_failure must be fail or skip, got {self.on_device_failure!r}")
        if self.sfm_fallback_per_image < 1:
            raise ValueError(f"sfm_fallback_per_image must be a positive point count, got {self.sfm_fallback_per_image}")
        if self.sfm_max_size < 1:
            raise ValueError(f"sfm_max_size must be a positive pixel count, got {self.sfm_max_size}")
        if self.checkpoint_every is not None and self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be >= 0 steps (0: no checkpoints), got {self.checkpoint_every}")
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        if self.step_rule not in ("fixed", "per_image"):
            raise ValueError(f"unknown step rule {self.step_rule!r} (fixed or per_image)")
        if self.steps_per_image < 1:
            raise ValueError(f"steps_per_image must be >= 1, got {self.steps_per_image}")
        if self.iters < 1:  # (read by the fixed rule; a step count all the same)
            raise ValueError(f"iters must be >= 1, got {self.iters}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.recalibrate and self.profile != "calibrate":
            raise ValueError(f"recalibrate must come with profile calibrate, whose cached profile it measures "
                             f"again (got profile {self.profile!r})")
        if any(int(k) < 1 for k in self.profile_counts):
            raise ValueError(f"profile counts must be positive, got {list(self.profile_counts)}")
        if self.faults and self.executor != "ray":
            raise ValueError("fault injection kills a role's process: it needs --executor ray")
        if self.backend not in ("auto", "native", "torch"):
            # the roles' fusions retrain on the CPU, and every emulated time is a CPU time: a GPU
            # trains one model (radiant train --backend gsplat, python -m radiant.bench gpu)
            raise ValueError(f"--backend {self.backend}: the hierarchy's roles train and fuse on the CPU "
                             "(auto, native or torch); gsplat on a GPU is `radiant train --backend gsplat`")


@cache
def field_docs(cls: type = RunConfig) -> dict[str, str]:
    """``{field: docstring}`` of a dataclass, read from the attribute docstrings in its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for a, b in zip(body, body[1:], strict=False):
        if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs
