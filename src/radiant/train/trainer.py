"""The 3DGS optimisation loop (Kerbl et al. 2023, as in gsplat's ``simple_trainer``) on our rasterizer.

One step renders one training view (random order, a new permutation every epoch), takes the loss
``(1-λ)·L1 + λ·(1-SSIM)`` (paper Eqn. 4), and steps one Adam per parameter group (positions with a
learning rate decaying exponentially from ``means_lr·extent`` to ``means_lr_final·extent``). The
active SH degree rises every ``sh_increase_every`` steps. Adaptive density control is gsplat's
:class:`~gsplat.strategy.DefaultStrategy` (clone / split by accumulated screen-space gradient,
prune by opacity and size) plus the opacity reset that gsplat 1.5.3 never performs (its test
``step % reset_every == 0 & step > 0`` parses as ``step % reset_every == (0 & step) > 0``, always
false). Checkpoints capture everything, so an interrupted run resumes bit-exactly on one thread.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gsplat.strategy import DefaultStrategy
from gsplat.strategy.ops import reset_opa
from torch import Tensor

from radiant._malloc import retain_freed_memory
from radiant.data import Camera
from radiant.gaussians import GaussianModel
from radiant.train.checkpoint import (
    FILENAME,
    CheckpointError,
    capture_global_rng,
    load_checkpoint,
    model_digest,
    restore_global_rng,
    save_checkpoint,
    views_digest,
)
from radiant.train.config import RUNTIME_ONLY_FIELDS, Schedule, TrainConfig, parse_background

PARAM_ORDER = ("means", "scales", "quats", "opacities", "sh0", "shN")
ProgressFn = Callable[[dict[str, Any]], None]


@dataclass
class TrainView:
    """One training image and the camera it was taken with."""

    camera: Camera
    image: Tensor  # [H, W, 3] float32 in [0, 1]


@dataclass
class TrainResult:
    model: GaussianModel
    steps: int
    """Optimisation steps done in all (including those before a resume)."""
    seconds: float
    """Wall time of the optimisation loop (summed over resumed segments)."""
    history: list[dict[str, Any]] = field(default_factory=list)
    """One record per step: step (0-based), loss, l1, ssim, psnr (of that training view), n_gaussians, sh_degree."""
    stats: dict[str, Any] = field(default_factory=dict)
    """Densification events, counts, schedule, checkpoint path, initial and final Gaussian counts."""


class RadiantDefaultStrategy(DefaultStrategy):
    """gsplat's DefaultStrategy with the opacity reset it means to do, and a log of what it did.

    Reset rule (3DGS / gsplat intent): after step ``s`` with ``0 < s < refine_stop_iter`` and
    ``s % reset_every == 0``, clamp every opacity to ``2·prune_opa`` and zero its Adam moments.
    ``events`` records ``(step, kind, count)`` for kind in clone, split, prune, reset.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.events: list[list[Any]] = []

    def step_post_backward(self, params, optimizers, state, step, info, packed=False):  # type: ignore[no-untyped-def]
        super().step_post_backward(params, optimizers, state, step, info, packed=packed)
        if step < self.refine_stop_iter and step > 0 and step % self.reset_every == 0:
            reset_opa(params=params, optimizers=optimizers, state=state, value=self.prune_opa * 2.0)
            self.events.append([int(step), "reset", int(len(params["opacities"]))])

    def _grow_gs(self, params, optimizers, state, step):  # type: ignore[no-untyped-def]
        n_dupli, n_split = super()._grow_gs(params, optimizers, state, step)
        self.events.append([int(step), "clone", int(n_dupli)])
        self.events.append([int(step), "split", int(n_split)])
        return n_dupli, n_split

    def _prune_gs(self, params, optimizers, state, step):  # type: ignore[no-untyped-def]
        n_prune = super()._prune_gs(params, optimizers, state, step)
        self.events.append([int(step), "prune", int(n_prune)])
        return n_prune


def scene_extent_of(cameras: Sequence[Camera]) -> float:
    """3DGS's scene scale of a camera set: 1.1 × the largest distance of a centre from their mean (1.0 if degenerate)."""
    if len(cameras) < 2:
        return 1.0
    c = np.stack([cam.center for cam in cameras])
    r = float(np.max(np.linalg.norm(c - c.mean(0), axis=1)))
    return 1.1 * r if r > 0 else 1.0


def set_threads(n: int | None) -> None:
    """Use ``n`` CPU threads in torch and, if it has the setting, the native rasterizer."""
    if n is None:
        return
    torch.set_num_threads(n)
    import radiant.render as render

    setter = getattr(render, "set_num_threads", None)
    if callable(setter):
        setter(n)


def active_sh_degree(step: int, sched: Schedule, max_degree: int) -> int:
    if sched.sh_increase_every <= 0:
        return max_degree
    return min(step // sched.sh_increase_every, max_degree)


def means_lr_at(step: int, total: int, config: TrainConfig, extent: float) -> float:
    """Exponential decay ``lr0 · (lr1/lr0)^(step/total)``, both times the scene extent (gsplat's ExponentialLR)."""
    if config.means_lr == 0:
        return 0.0
    frac = step / max(total, 1)
    return config.means_lr * extent * (config.means_lr_final / config.means_lr) ** frac


def _check_views(views: Sequence[TrainView]) -> None:
    if not views:
        raise ValueError("no training views given")
    for v in views:
        img = v.image
        if not isinstance(img, Tensor):
            raise ValueError(f"view {v.camera.name!r}: image must be a torch tensor, got {type(img).__name__}")
        want = (v.camera.height, v.camera.width, 3)
        if tuple(img.shape) != want:
            raise ValueError(f"view {v.camera.name!r}: image shape {tuple(img.shape)} does not match the camera {want}")
        if img.dtype != torch.float32:
            raise ValueError(f"view {v.camera.name!r}: image must be float32 in [0, 1], got {img.dtype}")


def _make_optimizers(params: torch.nn.ParameterDict, config: TrainConfig, extent: float) -> dict[str, torch.optim.Adam]:
    lrs = {
        "means": config.means_lr * extent,
        "scales": config.scales_lr,
        "quats": config.quats_lr,
        "opacities": config.opacities_lr,
        "sh0": config.sh0_lr,
        "shN": config.shN_lr_value,
    }
    return {name: torch.optim.Adam([{"params": [params[name]], "lr": lrs[name], "name": name}], eps=1e-15, fused=True)
            for name in PARAM_ORDER}


def _fingerprint(model: GaussianModel, views: Sequence[TrainView], config: TrainConfig, extent: float) -> dict[str, Any]:
    cfg = {k: v for k, v in config.to_dict().items() if k not in RUNTIME_ONLY_FIELDS}
    return {
        "config": json.dumps(cfg, sort_keys=True),
        "model": model_digest(model.tensors()),
        "n_gaussians": len(model),
        "views": views_digest(views),
        "n_views": len(views),
        "extent": float(extent),
    }


def _check_fingerprint(path: Path, saved: dict[str, Any], now: dict[str, Any]) -> None:
    if saved["config"] != now["config"]:
        a, b = json.loads(saved["config"]), json.loads(now["config"])
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise CheckpointError(f"{path}: checkpoint was made with a different configuration (differs in {diff})")
    if saved["n_views"] != now["n_views"] or saved["views"] != now["views"]:
        raise CheckpointError(
            f"{path}: checkpoint was made on other training views ({saved['n_views']} views then, "
            f"{now['n_views']} now, or different images/cameras)")
    if saved["model"] != now["model"]:
        raise CheckpointError(
            f"{path}: checkpoint was made from a different initial model ({saved['n_gaussians']} Gaussians then, "
            f"{now['n_gaussians']} now)")
    if not math.isclose(saved["extent"], now["extent"], rel_tol=1e-9):
        raise CheckpointError(f"{path}: checkpoint used scene extent {saved['extent']}, now {now['extent']}")


def _background_tensor(kind: Any, gen: torch.Generator) -> Tensor:  # [3]
    if kind == "black":
        return torch.zeros(3)
    if kind == "white":
        return torch.ones(3)
    if kind == "random":
        return torch.rand(3, generator=gen)
    return torch.tensor(kind, dtype=torch.float32)


class _Progress:
    """A rich progress bar (step, loss, PSNR, Gaussian count, steps/s), or a user callback, or nothing."""

    def __init__(self, progress: bool | ProgressFn, total: int, start: int) -> None:
        self.fn: ProgressFn | None = progress if callable(progress) else None
        self.bar = None
        if progress is True:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]:.4f}  PSNR {task.fields[psnr]:.2f}  "
                           "N {task.fields[n]:,}  {task.fields[rate]:.1f} steps/s"),
                TimeRemainingColumn(), transient=False)
            self.bar.start()
            self.task = self.bar.add_task("train", total=total, completed=start, loss=0.0, psnr=0.0, n=0, rate=0.0)

    def update(self, record: dict[str, Any]) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=record["step"] + 1, loss=record["loss_avg"],
                            psnr=record["psnr_avg"], n=record["n_gaussians"], rate=record["steps_per_s"])
        if self.fn is not None:
            self.fn(record)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def train_gaussians(
    model: GaussianModel,
    views: Sequence[TrainView],
    config: TrainConfig,
    *,
    scene_extent: float,
    progress: bool | ProgressFn = False,
    resume: Path | str | None = None,
) -> TrainResult:
    """Optimise ``model`` on ``views``; returns the trained model (``model`` itself is not modified).

    ``scene_extent`` scales the position learning rate and the densification size thresholds
    (use :func:`scene_extent_of` on the training cameras). ``progress``: True for a progress bar, or
    a callable receiving each step's record (raising from it interrupts the run, after that step's
    checkpoint). ``resume``: a checkpoint file (or its folder) of this same run (same configuration,
    views and initial model, else :class:`CheckpointError`); the run continues from its step and ends
    with the same model as an uninterrupted run (bit-exact with one thread). Seeds the global torch,
    numpy and python RNGs from ``config.seed``.
    """
    from radiant.render import rasterize
    from radiant.train.losses import photometric_loss

    _check_views(views)
    if len(model) == 0:
        raise ValueError("the initial model has no Gaussians to train")
    if not (scene_extent > 0 and math.isfinite(scene_extent)):
        raise ValueError(f"scene_extent must be positive and finite, got {scene_extent}")
    set_threads(config.num_threads)
    retain_freed_memory()  # each step reallocates its gradients: reuse the heap, not fresh pages
    sched = config.schedule()
    background = parse_background(config.background)
    model = model.detach().to("cpu").with_sh_degree(config.sh_degree)
    fingerprint = _fingerprint(model, views, config, scene_extent)
    ckpt_path = Path(config.checkpoint_dir) / FILENAME if config.checkpoint_dir else None

    strategy = RadiantDefaultStrategy(
        prune_opa=config.prune_opa, grow_grad2d=config.grow_grad2d, grow_scale3d=config.grow_scale3d,
        prune_scale3d=config.prune_scale3d, absgrad=config.absgrad, refine_start_iter=sched.densify_start,
        refine_stop_iter=sched.densify_stop, reset_every=sched.opacity_reset_every,
        refine_every=sched.densify_every)

    order_rng = np.random.default_rng(config.seed)
    bg_gen = torch.Generator().manual_seed(config.seed)
    history: list[dict[str, Any]] = []
    seconds_before = 0.0
    if resume is None:
        random.seed(config.seed)
        np.random.seed(config.seed)  # noqa: NPY002 - libraries (gsplat) draw from the global RNG
        torch.manual_seed(config.seed)
        params = model.as_params()
        optimizers = _make_optimizers(params, config, scene_extent)
        strategy_state = strategy.initialize_state(scene_scale=scene_extent)
        order: list[int] = []
        order_pos = 0
        start = 0
    else:
        resume_path = Path(resume)
        data = load_checkpoint(resume_path)
        _check_fingerprint(resume_path, data["fingerprint"], fingerprint)
        params = torch.nn.ParameterDict({k: torch.nn.Parameter(data["params"][k].clone()) for k in PARAM_ORDER})
        optimizers = _make_optimizers(params, config, scene_extent)
        for name in PARAM_ORDER:
            optimizers[name].load_state_dict(data["optimizers"][name])
        strategy_state = data["strategy_state"]
        strategy.events = [list(e) for e in data["strategy_events"]]
        restore_global_rng(data["rng"])
        order_rng.bit_generator.state = data["rng"]["order"]
        bg_gen.set_state(data["rng"]["background"])
        order = [int(i) for i in data["order"]]
        order_pos = int(data["order_pos"])
        start = int(data["step"])
        history = list(data["history"])
        seconds_before = float(data["seconds"])

    # Cameras as float32 tensors once, not every step.
    viewmats = [torch.as_tensor(v.camera.viewmat, dtype=torch.float32) for v in views]
    Ks = [torch.as_tensor(v.camera.K, dtype=torch.float32) for v in views]

    def checkpoint(done: int, seconds: float) -> None:
        if ckpt_path is None:
            return
        rng = capture_global_rng()
        rng["order"] = order_rng.bit_generator.state
        rng["background"] = bg_gen.get_state()
        save_checkpoint(ckpt_path, {
            "step": done,
            "config": config.to_json(),
            "params": {k: params[k].detach().clone() for k in PARAM_ORDER},
            "optimizers": {k: optimizers[k].state_dict() for k in PARAM_ORDER},
            "strategy_state": strategy_state,
            "strategy_events": strategy.events,
            "rng": rng,
            "order": order,
            "order_pos": order_pos,
            "fingerprint": fingerprint,
            "initial_model": model.tensors(),
            "history": history,
            "seconds": seconds,
        })

    bar = _Progress(progress, sched.total, start)
    t0 = time.perf_counter()
    loss_avg = psnr_avg = None
    try:
        for step in range(start, sched.total):
            if order_pos >= len(order):
                order = [int(i) for i in order_rng.permutation(len(views))]
                order_pos = 0
            vi = order[order_pos]
            order_pos += 1
            view = views[vi]
            sh_deg = active_sh_degree(step, sched, config.sh_degree)
            bg = _background_tensor(background, bg_gen)
            optimizers["means"].param_groups[0]["lr"] = means_lr_at(step, sched.total, config, scene_extent)

            render, _alpha, info = rasterize(
                params["means"], params["quats"], torch.exp(params["scales"]), torch.sigmoid(params["opacities"]),
                params["sh0"], viewmats[vi][None], Ks[vi][None], view.camera.width, view.camera.height,
                sh_degree=sh_deg, backgrounds=bg[None], backend=config.backend,  # type: ignore[arg-type]  # validated by rasterize
                sh_rest=params["shN"] if params["shN"].shape[1] > 0 else None, absgrad=config.densify and config.absgrad)
            if config.densify:
                strategy.step_pre_backward(params, optimizers, strategy_state, step, info)
            pred = render[0]  # [H, W, 3]
            gt = view.image
            loss, l1, ssim_val = photometric_loss(pred, gt, config.ssim_lambda)
            loss.backward()
            for opt in optimizers.values():
                opt.step()
                opt.zero_grad(set_to_none=True)
            if config.densify:
                strategy.step_post_backward(params, optimizers, strategy_state, step, info, packed=False)

            with torch.no_grad():
                mse = float(((pred.detach() - gt) ** 2).mean())
            psnr = -10.0 * math.log10(max(mse, 1e-12))
            lv = float(loss.detach())
            loss_avg = lv if loss_avg is None else 0.9 * loss_avg + 0.1 * lv
            psnr_avg = psnr if psnr_avg is None else 0.9 * psnr_avg + 0.1 * psnr
            n = int(len(params["means"]))
            history.append({"step": step, "view": view.camera.name, "loss": lv, "l1": float(l1.detach()),
                            "ssim": float(ssim_val.detach()), "psnr": psnr, "n_gaussians": n, "sh_degree": sh_deg})
            done = step + 1
            elapsed = time.perf_counter() - t0
            if config.checkpoint_every and done % config.checkpoint_every == 0 and done < sched.total:
                checkpoint(done, seconds_before + elapsed)
            bar.update({"step": step, "total": sched.total, "loss": lv, "loss_avg": loss_avg, "psnr": psnr,
                        "psnr_avg": psnr_avg, "n_gaussians": n, "sh_degree": sh_deg,
                        "steps_per_s": (done - start) / max(elapsed, 1e-9)})
    finally:
        bar.close()
    seconds = seconds_before + (time.perf_counter() - t0)
    checkpoint(sched.total, seconds)

    trained = GaussianModel.from_params(params)
    counts: dict[str, int] = {"clone": 0, "split": 0, "prune": 0, "reset": 0}
    for _s, kind, k in strategy.events:
        counts[kind] += k if kind != "reset" else 1
    stats = {
        "schedule": sched.__dict__,
        "initial_gaussians": len(model),
        "final_gaussians": len(trained),
        "densification_events": [list(e) for e in strategy.events],
        "densification_totals": counts,
        "checkpoint": str(ckpt_path) if ckpt_path else None,
        "resumed_from_step": start if resume is not None else None,
        "scene_extent": scene_extent,
    }
    return TrainResult(model=trained, steps=sched.total, seconds=seconds, history=history, stats=stats)
