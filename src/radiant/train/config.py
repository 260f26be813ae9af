"""Training configuration: :class:`TrainConfig` and its step schedule.

Defaults follow the 3DGS paper and gsplat's ``simple_trainer`` (Adam learning rates, λ = 0.2,
densification from step 500 every 100 steps until 15,000, opacity reset every 3,000, SH degree
raised every 1,000 steps, 20,000 steps in all). Every step count is multiplied by
``steps_scaler`` so the same schedule runs short on a CPU (0.35 → 7,000 steps).

Each field's docstring is also its ``radiant train`` help text (see :func:`field_docs`).
"""

from __future__ import annotations

import ast
import functools
import inspect
import json
import textwrap
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

from radiant._threads import threads_problem

if TYPE_CHECKING:
    import torch

BACKGROUND_NAMES = ("black", "white", "random")
Background = str | tuple[float, float, float]


@dataclass(frozen=True)
class Schedule:
    """The step counts of one run after ``steps_scaler`` (all in optimisation steps)."""

    total: int
    densify_start: int
    densify_every: int
    densify_stop: int
    opacity_reset_every: int
    sh_increase_every: int


@dataclass
class TrainConfig:
    """How to optimise one 3DGS model (a device's job, the centralized baseline, or aggregation)."""

    iters: int = 20_000
    """Optimisation steps before scaling (one training view per step)."""
    steps_scaler: float = 1.0
    """Multiplies every step count (total, densification schedule, opacity reset, SH schedule); 0.35 gives 7,000 steps."""
    sh_degree: int = 3
    """Highest spherical-harmonics degree of the model's colour."""
    sh_increase_every: int = 1000
    """Raise the active SH degree by one every this many steps (0: use sh_degree from the first step)."""
    ssim_lambda: float = 0.2
    """λ of the loss (1-λ)·L1 + λ·(1-SSIM) (paper Eqn. 4)."""
    background: Background = "black"
    """Background composited behind the Gaussians while training: black, white, random (a new colour every step) or r,g,b in [0,1]."""
    seed: int = 0
    """Seed of every random choice (view order, random backgrounds, splits); the same seed repeats a run."""
    densify: bool = True
    """Adaptive density control (clone, split, prune, opacity reset); off = pure optimisation of the given Gaussians."""
    densify_start: int = 500
    """First step of densification (before scaling)."""
    densify_every: int = 100
    """Densify every this many steps (before scaling)."""
    densify_stop: int = 15_000
    """Last step of densification and opacity resets (before scaling)."""
    opacity_reset_every: int = 3000
    """Reset all opacities to 2·prune_opa every this many steps while densifying (before scaling)."""
    grow_grad2d: float = 0.0002
    """Clone or split Gaussians whose mean screen-space position gradient exceeds this."""
    absgrad: bool = False
    """Densify by the accumulated absolute screen-space gradient (AbsGS, gsplat's ``absgrad``) instead of the gradient's norm; use a grow_grad2d about 4x larger."""
    grow_scale3d: float = 0.01
    """Gaussians larger than this fraction of the scene extent are split, smaller ones cloned."""
    prune_opa: float = 0.005
    """Prune Gaussians whose opacity falls below this."""
    prune_scale3d: float = 0.1
    """After the first opacity reset, prune Gaussians larger than this fraction of the scene extent."""
    opacity_reg: float = 0.0
    """Weight of the mean opacity added to the loss (gsplat's ``opacity_reg``): Gaussians that no view needs opaque fade and are pruned, so fewer floaters stand in front of the views a model was not trained on (0: none)."""
    means_lr: float = 1.6e-4
    """Initial learning rate of the positions, times the scene extent."""
    means_lr_final: float = 1.6e-6
    """Final learning rate of the positions, times the scene extent (exponential decay over the run)."""
    scales_lr: float = 5e-3
    """Learning rate of the log-scales."""
    quats_lr: float = 1e-3
    """Learning rate of the rotations."""
    opacities_lr: float = 5e-2
    """Learning rate of the opacity logits."""
    sh0_lr: float = 2.5e-3
    """Learning rate of the SH DC band."""
    shN_lr: float | None = None
    """Learning rate of the higher SH bands (default sh0_lr / 20)."""
    visible_adam: bool = False
    """Each step's Adam updates only the Gaussians its view sees; the others keep their parameters and moments (gsplat's ``visible_adam``, Taming 3DGS's sparse update; radiant.train.adam). Cheaper where a view sees a small part of the model; False: torch's Adam on every Gaussian."""
    spatial_order: bool = True
    """Keep the Gaussians in Morton order of their centres (at the start and after every densification), so that those a view sees are runs of consecutive rows for the per-Gaussian passes (radiant.gaussians.order); False: the order they come in, clones and splits appended."""
    backend: str = "auto"
    """Rasterizer backend: auto, native, torch or gsplat."""
    checkpoint_every: int = 0
    """Save a checkpoint every this many steps (0: only at the end); needs checkpoint_dir."""
    checkpoint_dir: str | None = None
    """Folder for checkpoint.npz (none: no checkpoints)."""
    num_threads: int | None = None
    """CPU threads for torch and the native rasterizer (default: leave as is)."""

    def __post_init__(self) -> None:
        self.background = parse_background(self.background)  # normalised: a name or an RGB tuple
        for f in fields(self):  # a string such as "False" would be truthy: flags must be booleans
            if f.type == "bool" and not isinstance(getattr(self, f.name), bool):
                raise ValueError(f"{f.name} must be true or false, got {getattr(self, f.name)!r}")
        if self.iters < 0:
            raise ValueError(f"iters must be >= 0, got {self.iters}")
        if self.seed < 0:  # numpy's generators take none below 0
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not self.steps_scaler > 0:
            raise ValueError(f"steps_scaler must be positive, got {self.steps_scaler}")
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"sh_degree must be 0..3, got {self.sh_degree}")
        if not 0.0 <= self.ssim_lambda <= 1.0:
            raise ValueError(f"ssim_lambda must be in [0, 1], got {self.ssim_lambda}")
        if not 0.0 <= self.prune_opa < 0.5:  # the opacity reset sets 2 * prune_opa, an opacity below 1
            raise ValueError(f"prune_opa must be in [0, 0.5) (opacity resets set 2 x prune_opa), got {self.prune_opa}")
        if self.densify and self.prune_opa == 0.0:  # a reset to opacity 0 is a logit of -inf: no Gaussian comes back
            raise ValueError("prune_opa must be above 0 when densifying (an opacity reset sets every opacity to "
                             "2 x prune_opa, and at 0 no Gaussian is visible again); to prune almost nothing give "
                             "a small value such as 1e-4")
        if not self.opacity_reg >= 0:
            raise ValueError(f"opacity_reg must be >= 0, got {self.opacity_reg}")
        for name in ("densify_start", "sh_increase_every", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("densify_every", "opacity_reset_every"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("means_lr", "means_lr_final", "scales_lr", "quats_lr", "opacities_lr", "sh0_lr"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.shN_lr is not None and not self.shN_lr >= 0:
            raise ValueError(f"shN_lr must be >= 0, got {self.shN_lr}")
        if self.means_lr > 0 and self.means_lr_final <= 0:
            raise ValueError("means_lr_final must be positive when means_lr is (exponential decay)")
        if self.backend not in ("auto", "native", "torch", "gsplat"):
            raise ValueError(f"backend must be auto, native, torch or gsplat, got {self.backend!r}")
        if (why := threads_problem(self.num_threads)) is not None:
            raise ValueError(f"num_threads {why}")

    # ------------------------------------------------------------------ schedule
    def schedule(self) -> Schedule:
        """Step counts of this run: each configured count × ``steps_scaler``, rounded (periods at least 1)."""
        s = self.steps_scaler
        return Schedule(
            total=int(round(self.iters * s)),
            densify_start=int(round(self.densify_start * s)),
            densify_every=max(1, int(round(self.densify_every * s))),
            densify_stop=int(round(self.densify_stop * s)),
            opacity_reset_every=max(1, int(round(self.opacity_reset_every * s))),
            # (0 means the full degree at once: a period set is at least 1 step, as the others)
            sh_increase_every=max(1, int(round(self.sh_increase_every * s))) if self.sh_increase_every > 0 else 0,
        )

    @property
    def shN_lr_value(self) -> float:
        return self.sh0_lr / 20.0 if self.shN_lr is None else self.shN_lr

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if isinstance(d["background"], tuple):
            d["background"] = list(d["background"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig fields: {sorted(unknown)}")
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


#: Densification of a device's job in the hierarchy (``radiant run``, the experiments and their
#: centralized baseline; issue 17): AbsGS with a threshold fit for small images. gsplat's default
#: (plain gradient, 0.0002) grew devices of ~25 images at 160x120 from ~2k SfM points to 80k-215k
#: Gaussians in 2,000 steps, 8.7x the centralized model per area; with these settings the
#: centralized 7,000-step model reaches 28.44 dB with 105k Gaussians (docs/train.md). A trainer
#: called directly keeps gsplat's defaults.
DEVICE_DENSIFICATION: dict[str, Any] = {"absgrad": True, "grow_grad2d": 0.004}

# Fields that do not change what a run computes; a checkpoint may be resumed with other values.
RUNTIME_ONLY_FIELDS = frozenset({"checkpoint_every", "checkpoint_dir", "num_threads"})


def training_device(config: TrainConfig) -> torch.device:  # (torch imported here: this module stays light)
    """Where ``config``'s run keeps its parameters, images and optimiser state: the CUDA device with
    ``backend="gsplat"`` (a ValueError where torch sees none), the CPU otherwise. ``auto`` trains on
    the CPU with the native kernel also where a GPU is present: the hierarchy's emulated times are
    CPU times (radiant.runtime), and a GPU run is asked for by name."""
    import torch

    return gsplat_device("trains") if config.backend == "gsplat" else torch.device("cpu")


def gsplat_device(doing: str) -> torch.device:
    """The CUDA device the gsplat backend ``doing`` ("trains", "renders") its work on; a ValueError
    where torch sees none."""
    import torch

    if not torch.cuda.is_available():
        raise ValueError(f"backend gsplat {doing} on a CUDA device, and torch sees none here "
                         "(give backend native or auto for the CPU kernel)")
    return torch.device("cuda")


def parse_background(value: Background | list[float]) -> Background:
    """``"black" | "white" | "random"`` or an RGB triple in [0, 1] (also the string ``"r,g,b"``)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if v in BACKGROUND_NAMES:
            return v
        parts = v.split(",")
        if len(parts) == 3:
            try:
                rgb = tuple(float(p) for p in parts)
            except ValueError:
                rgb = ()
            if len(rgb) == 3:
                return parse_background(rgb)  # type: ignore[arg-type]
        raise ValueError(f"background must be black, white, random or r,g,b in [0,1], got {value!r}")
    rgb = tuple(float(x) for x in value)
    if len(rgb) != 3 or not all(0.0 <= x <= 1.0 for x in rgb):
        raise ValueError(f"background colour must be three values in [0, 1], got {value!r}")
    return rgb  # type: ignore[return-value]


def background_rgb(value: Background | list[float]) -> tuple[float, float, float] | None:
    """The colour of a fixed background (:func:`parse_background`'s names as their colours), None
    for ``random``."""
    named = {"black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0)}
    bg = parse_background(value)
    if isinstance(bg, str):
        return named.get(bg)
    return (float(bg[0]), float(bg[1]), float(bg[2]))


@functools.cache
def field_docs() -> dict[str, str]:
    """``{field name: docstring}`` of :class:`TrainConfig`, read from the attribute docstrings in its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(TrainConfig)))
    cls = tree.body[0]
    assert isinstance(cls, ast.ClassDef)
    docs: dict[str, str] = {}
    body = cls.body
    for node, nxt in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs
