"""Aggregate, the paper's fusion (§III-D, Fig. 8): concatenate parts, retrain on synthetic views.

Each part ``n`` (a device model at an edge, an edge model at the cloud) comes with the cameras
it was trained for. Its synthetic views ``I^r = R(C^n, G^n)`` are rendered once, from that part
alone, at its own cameras. The parts are concatenated, ``G = ∪_n G^n``, and ``G`` is optimised
for ``E`` epochs (one epoch = one pass over all synthetic views) with the Eqn. 4 loss
``(1-λ) L1(R(C, G), I^r) + λ D-SSIM(R(C, G), I^r)`` through the ordinary trainer with
densification off. No ground-truth image is used: the targets are renderings of models.

Retraining choices (see docs/hierarchy.md for the measurements behind them):

- what is optimised: all parameters (``optimise="all"``, default) or only appearance
  (colours and opacities; means, scales, rotations frozen: ``optimise="appearance"``);
- learning rates: the trainer's late-stage rates (positions at ``means_lr_final``, the rest at
  their usual constant rates), since the parts are already converged models;
- a fresh Adam state (device optimiser state never crosses a tier, and it would describe the
  parts' own losses, not the concatenation's);
- no densification, no opacity reset; at the end Gaussians whose opacity fell below
  ``prune_opacity`` are removed (retraining drives duplicated, overlapping Gaussians at the
  seams transparent, and dropping them shrinks the uploaded model).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal

import torch

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel, spatial_order

if TYPE_CHECKING:
    from radiant.train import TrainView


@dataclass(frozen=True)
class AggregationPart:
    """One model to be fused, with the cameras its synthetic views are rendered at (no pixels)."""

    name: str
    model: GaussianModel
    cameras: tuple[Camera, ...]


@dataclass
class AggregateConfig:
    """How aggregation retrains (the defaults are the documented choice)."""

    epochs: int = 10
    optimise: Literal["all", "appearance"] = "all"
    prune_opacity: float = 0.005
    ssim_lambda: float = 0.2
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    backend: str = "auto"
    seed: int = 0
    lr_scale: float = 8.0
    """Multiplies every retraining learning rate (1.0 = the trainer's late-stage rates); with
    ``lr_final_scale``, the multiple at the first step. The paper's aggregation: 1.0."""
    lr_final_scale: float | None = 1.0
    """Under the owned aggregation (radiant.aggregate.refine), every learning rate decays
    exponentially from ``lr_scale`` times the late-stage rate at the first step to this multiple at
    the last step ``epochs`` allows (None: ``lr_scale`` throughout; the paper's aggregation keeps
    ``lr_scale`` constant). 8 → 1 retrains in 4 epochs what 10 at a constant 1 did (docs/hierarchy.md)."""
    num_threads: int | None = None
    adam: Literal["dense", "visible"] = "dense"
    """dense: torch's Adam on every Gaussian; visible: each step updates only the Gaussians its view
    sees, the others keep their parameters and moments (gsplat's SelectiveAdam,
    radiant.train.adam.step_and_zero_grad's ``rows``). Visible saved 11-14 % of the default-scale
    cloud's fusion at ten epochs for 0.01-0.03 dB, but cost the demo 0.26 dB at its three epochs
    and saved it nothing at ten (docs/hierarchy.md), so the default stays torch's."""
    spatial_order: bool = True
    """Retrain with the Gaussians in Morton order (radiant.train.TrainConfig.spatial_order); the fused model comes back in the order of the concatenation."""
    # --- issue 17 (radiant.aggregate.owned); aggregate_models, the paper's aggregation, ignores them
    ownership: Literal["footprint", "none"] = "footprint"
    """footprint: before retraining, where parts overlap each Gaussian is kept from one part only
    (radiant.aggregate.ownership); none: plain concatenation, as in the paper."""
    retrain: Literal["overlap", "all"] = "overlap"
    """overlap: the model is optimised on the synthetic views that see ground two or more parts'
    cameras see (from every side), every Gaussian they see trainable; all: on every view."""
    view_overlap_share: float = 0.25
    """Under ``retrain="overlap"``, a synthetic view is used when at least this share of its ground
    footprint lies where parts overlap (a view that shows little of it costs a step as any other but
    constrains few of the retrained Gaussians)."""
    stop_rel: float = 0.02
    """Retraining stops after the first epoch whose mean synthetic-view loss fell by less than this
    fraction of the previous epoch's (``epochs`` is then the most it runs; 0: always ``epochs``)."""
    compact_tol: float = 0.005
    """After retraining, remove the Gaussians whose removal changes no pixel of any synthetic view by
    more than this (colours in [0, 1]; radiant.aggregate.compact); 0: remove none."""

    def __post_init__(self) -> None:
        if self.epochs < 0:
            raise ValueError(f"aggregation epochs must be >= 0, got {self.epochs}")
        if self.backend == "gsplat":  # the retraining and compaction keep their tensors on the CPU
            raise ValueError("aggregation backend must be auto, native or torch: the fusions retrain on the CPU")
        if self.optimise not in ("all", "appearance"):
            raise ValueError(f"aggregation optimise must be 'all' or 'appearance', got {self.optimise!r}")
        if self.ownership not in ("footprint", "none"):
            raise ValueError(f"aggregation ownership must be 'footprint' or 'none', got {self.ownership!r}")
        if self.adam not in ("dense", "visible"):
            raise ValueError(f"aggregation adam must be 'dense' or 'visible', got {self.adam!r}")
        if self.retrain not in ("overlap", "all"):
            raise ValueError(f"aggregation retrain must be 'overlap' or 'all', got {self.retrain!r}")
        if not 0.0 <= self.view_overlap_share <= 1.0:
            raise ValueError(f"view_overlap_share must be in [0, 1], got {self.view_overlap_share}")
        if self.lr_scale <= 0 or (self.lr_final_scale is not None and self.lr_final_scale <= 0):
            raise ValueError(f"lr_scale and lr_final_scale must be > 0, got {self.lr_scale}, {self.lr_final_scale}")
        if not 0.0 <= self.stop_rel < 1.0 or not 0.0 <= self.compact_tol < 1.0:
            raise ValueError(f"stop_rel and compact_tol must be in [0, 1), got {self.stop_rel}, {self.compact_tol}")

    @property
    def paper(self) -> bool:
        """True when every issue-17 refinement is off: the paper's aggregation (aggregate_models)."""
        return (self.ownership == "none" and self.retrain == "all" and self.stop_rel == 0 and self.compact_tol == 0
                and self.lr_final_scale is None)

    @classmethod
    def paper_defaults(cls, **kw) -> AggregateConfig:
        """The paper's aggregation: plain concatenation, every Gaussian on every view for ``epochs``."""
        return cls(**{"ownership": "none", "retrain": "all", "stop_rel": 0.0, "compact_tol": 0.0, "lr_scale": 1.0,
                      "lr_final_scale": None, **kw})


@dataclass
class SyntheticViews:
    """Synthetic views of all parts, rendered once (the aggregation's training set)."""

    cameras: list[Camera]
    images: list[torch.Tensor]  # each [H, W, 3] float32 in [0, 1]
    source: list[str]  # part name each view was rendered from
    seconds: float

    def __len__(self) -> int:
        return len(self.cameras)

    def train_views(self) -> list[TrainView]:
        """The views as the trainer's training set (each synthetic image at its camera)."""
        from radiant.train import TrainView

        return [TrainView(camera=c, image=im) for c, im in zip(self.cameras, self.images, strict=True)]


@dataclass
class AggregateResult:
    model: GaussianModel
    epochs: int
    steps: int
    n_views: int
    render_s: float
    retrain_s: float
    pruned: int
    gaussians_in: int
    history: list[dict] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        return self.render_s + self.retrain_s


def render_synthetic_views(
    parts: Sequence[AggregationPart],
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
    backend: str = "auto",
) -> SyntheticViews:
    """``I^r = R(C^n, G^n)`` for every part ``n`` at each of its own cameras (part alone)."""
    from radiant.train import render_views

    t0 = time.perf_counter()
    cams: list[Camera] = []
    imgs: list[torch.Tensor] = []
    src: list[str] = []
    for part in parts:
        # An empty part (a device that failed) has nothing to teach: rendering it would give
        # background images that train its neighbours' Gaussians away.
        if not part.cameras or len(part.model) == 0:
            continue
        rendered = _render_all(part.model, list(part.cameras), background, backend, render_views)
        cams.extend(part.cameras)
        imgs.extend(rendered)
        src.extend([part.name] * len(part.cameras))
    return SyntheticViews(cams, imgs, src, time.perf_counter() - t0)


def _render_all(model: GaussianModel, cameras: list[Camera], background, backend: str, render_views) -> list:
    """Renders [H, W, 3] of ``model`` at ``cameras`` (grouped by image size)."""
    out: dict[str, torch.Tensor] = {}
    sizes = sorted({(c.width, c.height) for c in cameras})
    for size in sizes:
        group = [c for c in cameras if (c.width, c.height) == size]
        with torch.no_grad():
            imgs = render_views(model, group, background=background, backend=backend)
        for c, im in zip(group, imgs, strict=True):
            out[c.name] = im.detach().clamp(0, 1).contiguous()
    return [out[c.name] for c in cameras]


def retrain_config(config: AggregateConfig, steps: int, sh_degree: int = 3):  # -> radiant.train.TrainConfig
    """The trainer configuration for ``steps`` retraining steps under ``config``."""
    from radiant.train import TrainConfig

    base = TrainConfig()
    s = config.lr_scale
    means_lr = base.means_lr_final * s
    kwargs = dict(
        iters=max(steps, 1),
        steps_scaler=1.0,
        densify=False,
        ssim_lambda=config.ssim_lambda,
        background=tuple(config.background),
        seed=config.seed,
        means_lr=means_lr,
        means_lr_final=means_lr,
        scales_lr=base.scales_lr * s,
        quats_lr=base.quats_lr * s,
        opacities_lr=base.opacities_lr * s,
        sh0_lr=base.sh0_lr * s,
        shN_lr=base.shN_lr_value * s,
        backend=config.backend,
        spatial_order=config.spatial_order,
        visible_adam=config.adam == "visible",
    )
    if config.optimise == "appearance":
        kwargs.update(means_lr=0.0, means_lr_final=0.0, scales_lr=0.0, quats_lr=0.0)
    if config.num_threads is not None:
        kwargs["num_threads"] = config.num_threads
    # The parts are finished models: the full SH degree is active from the first step
    # (sh_increase_every=0); densify=False also turns off opacity resets.
    kwargs.update(sh_increase_every=0, sh_degree=sh_degree, checkpoint_every=0, checkpoint_dir=None)
    return TrainConfig(**kwargs)  # type: ignore[arg-type]


def aggregate_models(
    parts: Sequence[AggregationPart],
    config: AggregateConfig | None = None,
    *,
    views: SyntheticViews | None = None,
    progress: bool | Callable[[dict], None] = False,
) -> AggregateResult:
    """Fuse ``parts`` by concatenation and synthetic-view retraining (see module docstring).

    ``views`` may be passed to reuse synthetic views rendered earlier for the same parts.
    Parts with empty models contribute neither Gaussians nor views.
    """
    from radiant.train import scene_extent_of, train_gaussians

    cfg = config or AggregateConfig.paper_defaults()
    if not parts:
        raise ValueError("aggregate: no parts to fuse")
    nonempty = [p.model for p in parts if len(p.model) > 0]
    degree = max((p.model.sh_degree for p in parts), default=3)
    concat = GaussianModel.concatenate(nonempty) if nonempty else GaussianModel.empty(degree)
    n_in = len(concat)
    if cfg.epochs == 0 or n_in == 0:
        return AggregateResult(concat.detach(), cfg.epochs if n_in else 0, 0, 0, 0.0, 0.0, 0, n_in)
    if views is None:
        views = render_synthetic_views(parts, cfg.background, cfg.backend)
    train_views = views.train_views()
    if not train_views:
        return AggregateResult(concat.detach(), 0, 0, 0, views.seconds, 0.0, 0, n_in)
    steps = cfg.epochs * len(train_views)
    all_cams = [c for p in parts for c in p.cameras]
    t0 = time.perf_counter()
    # retrained in Morton order (the trainer's spatial_order), handed back in the concatenation's
    order = spatial_order(concat.means) if cfg.spatial_order else torch.arange(n_in)
    result = train_gaussians(concat.select(order), train_views,
                             replace(retrain_config(cfg, steps, concat.sh_degree), spatial_order=False),
                             scene_extent=scene_extent_of(all_cams), progress=progress)
    model = result.model.detach().select(torch.argsort(order))
    pruned = 0
    if cfg.prune_opacity > 0:
        keep = model.activated_opacities() >= cfg.prune_opacity
        pruned = int((~keep).sum())
        model = model.select(keep)
    retrain_s = time.perf_counter() - t0
    return AggregateResult(model, cfg.epochs, int(result.steps), len(train_views), views.seconds, retrain_s,
                           pruned, n_in, list(result.history))
