"""The two sizes of the paper experiments: the default (realistic) scale and ``--quick``.

Every method of one scale trains with the same device settings; only the centralized baseline
trains to its own standard schedule (7,000 steps of the 3DGS schedule at the default scale).

Device steps follow the per-image step rule (``RunConfig.step_rule = "per_image"``, as
``radiant run`` does by default): with a fixed count a device's time hardly follows its image
count, so ARP and RTP would have nothing real to balance (docs/decisions.md, "Step rule"). At
the default scale 220 steps per image, as ``radiant run``'s default, give every device of both
systems on the default synthetic scene about 2,000 steps or more (System 2's smallest share, 9
images: 1,980; its mean, 19.4 images: 4,270): the size issue 17 sets for its targets. A device
given fewer images trains proportionally fewer steps, as every device of a per-image run does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from radiant.plan.system import resolve_system_path
from radiant.runtime.config import RunConfig

Planner = Literal["radiant", "even"]


@dataclass(frozen=True)
class ExperimentScale:
    """Training sizes shared by every method of one experiment."""

    name: str
    downscale: float
    """Images loaded downscaled by this factor (the synthetic scene is 160×120)."""
    steps_per_image: int
    """Device steps per image before ``steps_scaler`` (per-image step rule)."""
    steps_scaler: float
    epochs: int
    """Aggregation epochs at the edges and the cloud; also the Fed3DGS-style distillation epochs."""
    centralized_steps: int
    """Steps of the centralized baseline."""
    centralized_schedule: Literal["paper", "short"]
    """paper: the 3DGS schedule scaled to ``centralized_steps`` (densify every 35 steps at 7,000);
    short: the devices' short-run schedule (the scaled one would densify every 5 steps at 1,000)."""
    fusion_epochs: tuple[int, ...]
    """Aggregation epoch counts of the fusion sweep (Fig. 11)."""

    def device_steps_per_image(self) -> float:
        return self.steps_per_image * self.steps_scaler

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fusion_epochs"] = list(self.fusion_epochs)
        d["device_steps_per_image"] = self.device_steps_per_image()
        return d


#: ≥ 160×120 (the synthetic scene's full size), about 2,000 steps or more for every device, the
#: paper's 10 aggregation epochs, the 7,000-step centralized standard.
DEFAULT_SCALE = ExperimentScale("default", downscale=1.0, steps_per_image=220, steps_scaler=1.0, epochs=10,
                                centralized_steps=7000, centralized_schedule="paper", fusion_epochs=(0, 1, 2, 5, 10))
#: The first-look sizes of the experiments (``--quick``): 80×60, 15 steps per image (about 300
#: for a System 2 device), 3 epochs; the centralized baseline keeps the ratio of its steps to a mean
#: device's that the default had at 110 steps per image (7,000 / 2,140 ≈ 3.3).
QUICK_SCALE = ExperimentScale("quick", downscale=2.0, steps_per_image=100, steps_scaler=0.15, epochs=3,
                              centralized_steps=1000, centralized_schedule="short", fusion_epochs=(0, 1, 3))


@dataclass(frozen=True)
class ExperimentSettings:
    """What every run of one experiment folder shares (the scale, the machine's threads, ...)."""

    scene: Path
    out: Path
    scale: ExperimentScale
    systems: tuple[str, ...] = ("system1", "system2")
    seed: int = 0
    num_threads: int | None = None
    backend: str = "auto"
    with_lpips: bool = True
    progress: bool = True
    profile: str = "calibrate"
    profile_cache: Path | None = None
    jobs: int = 1
    """Processes that train the experiment's stages at once (``experiments.lanes``); the results do
    not depend on it, only the wall time."""

    def run_config(self, system: str, planner: Planner, out: Path) -> RunConfig:
        """The hierarchy run of ``planner`` on ``system`` at this scale (local executor: the
        roles run one after another in this process; emulated times are per role, see runtime.clock)."""
        s = self.scale
        return RunConfig(scene=self.scene, system=resolve_system_path(system), out=out, planner=planner,
                         steps_scaler=s.steps_scaler, step_rule="per_image", steps_per_image=s.steps_per_image,
                         epochs=s.epochs, downscale=s.downscale, schedule="short", seed=self.seed,
                         backend=self.backend, num_threads=self.num_threads, with_lpips=self.with_lpips,
                         progress=self.progress, executor="local", profile=self.profile,
                         profile_cache=self.profile_cache)

    def identity(self) -> dict[str, Any]:
        """What a kept result must have been made with to be reused."""
        return {"scene": str(Path(self.scene).resolve()), "scale": self.scale.as_dict(), "seed": self.seed,
                "backend": self.backend, "lpips": self.with_lpips, "profile": self.profile}
