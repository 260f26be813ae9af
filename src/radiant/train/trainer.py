"""The 3DGS optimisation loop (Kerbl et al. 2023, as in gsplat's ``simple_trainer``) on our rasterizer.

One step renders one training view (random order, a new permutation every epoch), takes the loss
``(1-λ)·L1 + λ·(1-SSIM)`` (paper Eqn. 4), and steps one Adam per parameter group (positions with a
learning rate decaying exponentially from ``means_lr·extent`` to ``means_lr_final·extent``). The
active SH degree rises every ``sh_increase_every`` steps. Adaptive density control is
:mod:`radiant.train.densify`. The loop's state is a :class:`~radiant.train.state.TrainState`;
checkpoints capture all of it, so an interrupted run resumes bit-exactly on one thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from radiant._malloc import retain_freed_memory
from radiant._threads import threads_problem
from radiant.data import Camera
from radiant.errors import raise_lost_interrupt
from radiant.gaussians import GaussianModel
from radiant.train.checkpoint import FILENAME
from radiant.train.config import Schedule, TrainConfig, parse_background
from radiant.train.densify import densification_strategy, densification_totals
from radiant.train.state import TrainState, check_fingerprint, run_fingerprint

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
    cpu_seconds: float = 0.0
    """The process's CPU time in the loop, every thread (summed over resumed segments)."""
    history: list[dict[str, Any]] = field(default_factory=list)
    """One record per step: step (0-based), loss, l1, ssim, psnr (of that training view), n_gaussians, sh_degree."""
    stats: dict[str, Any] = field(default_factory=dict)
    """Densification events, counts, schedule, checkpoint path, initial and final Gaussian counts."""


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
    if (why := threads_problem(n)) is not None:
        raise ValueError(f"the number of threads {why}")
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
    until: int | None = None,
) -> TrainResult:
    """Optimise ``model`` on ``views``; returns the trained model (``model`` itself is not modified).

    ``scene_extent`` scales the position learning rate and the densification size thresholds
    (use :func:`scene_extent_of` on the training cameras). ``progress``: True for a progress bar, or
    a callable receiving each step's record (raising from it interrupts the run, after that step's
    checkpoint). ``resume``: a checkpoint file (or its folder) of this same run (same configuration,
    views and initial model, else :class:`CheckpointError`); the run continues from its step and ends
    with the same model as an uninterrupted run (bit-exact with one thread). ``until``: stop after
    that many steps of ``config``'s schedule, which is otherwise unchanged (the first ``until`` steps
    of the full run: a calibration times part of a run, ``radiant.runtime.cost_measurement``). Seeds the
    global torch, numpy and python RNGs from ``config.seed``.
    """
    from radiant.render import rasterize, visible_rows
    from radiant.train.losses import photometric_loss

    _check_views(views)
    if len(model) == 0:
        raise ValueError("the initial model has no Gaussians to train")
    if not (scene_extent > 0 and math.isfinite(scene_extent)):
        raise ValueError(f"scene_extent must be positive and finite, got {scene_extent}")
    if until is not None and until < 0:
        raise ValueError(f"until must be >= 0, got {until}")
    set_threads(config.num_threads)
    retain_freed_memory()  # each step reallocates its gradients: reuse the heap, not fresh pages
    sched = config.schedule()
    background = parse_background(config.background)
    ckpt_path = Path(config.checkpoint_dir) / FILENAME if config.checkpoint_dir else None
    if resume is None:
        state = TrainState.fresh(model, views, config, scene_extent=scene_extent)
    else:
        state = TrainState.from_checkpoint(resume)
        check_fingerprint(Path(resume), state.fingerprint, run_fingerprint(
            model.detach().to("cpu").with_sh_degree(config.sh_degree), views, config, scene_extent))
        state.config = config  # equal but for runtime-only fields (threads, checkpointing): use today's
    start, seconds_before, cpu_before = state.step, state.seconds, state.cpu_seconds
    end = sched.total if until is None else max(min(until, sched.total), start)
    strategy = densification_strategy(config)
    strategy.events = state.events
    params, optimizers = state.params, state.optimizers
    state.install_global_rng()

    # Cameras as float32 tensors once, not every step, and the images, where the parameters are
    # (the CPU, or the CUDA device of the gsplat backend: training_device)
    device = params["means"].device
    if device.type == "cuda":
        # gsplat's splits draw from the CUDA generator, which the global RNG state (CPU) does not hold:
        # seeded from the run's seed (and the step a resume starts at), not left at torch's default
        torch.cuda.manual_seed_all(config.seed + start)
    viewmats = [torch.as_tensor(v.camera.viewmat, dtype=torch.float32).to(device) for v in views]
    Ks = [torch.as_tensor(v.camera.K, dtype=torch.float32).to(device) for v in views]
    images = [v.image.to(device) for v in views]

    bar = _Progress(progress, sched.total, start)
    t0, c0 = time.perf_counter(), time.process_time()
    loss_avg = psnr_avg = None
    try:
        for step in range(start, end):
            raise_lost_interrupt()  # a Ctrl-C the last step's finalisers swallowed (radiant.errors)
            if state.order_pos >= len(state.order):
                state.order = [int(i) for i in state.order_rng.permutation(len(views))]
                state.order_pos = 0
            vi = state.order[state.order_pos]
            state.order_pos += 1
            view = views[vi]
            sh_deg = active_sh_degree(step, sched, config.sh_degree)
            bg = _background_tensor(background, state.background_rng).to(device)
            optimizers["means"].param_groups[0]["lr"] = means_lr_at(step, sched.total, config, scene_extent)
            # the screen-space statistics feed densification only: past its last step the backward
            # need not compute |dL/dmeans2d| (the parameters' gradients are the same either way)
            densifying = config.densify and step < sched.densify_stop

            render, _alpha, info = rasterize(
                params["means"], params["quats"], torch.exp(params["scales"]), torch.sigmoid(params["opacities"]),
                params["sh0"], viewmats[vi][None], Ks[vi][None], view.camera.width, view.camera.height,
                sh_degree=sh_deg, backgrounds=bg[None], backend=config.backend,  # type: ignore[arg-type]  # validated by rasterize
                sh_rest=params["shN"] if params["shN"].shape[1] > 0 else None, absgrad=densifying and config.absgrad)
            if densifying:
                strategy.step_pre_backward(params, optimizers, state.strategy_state, step, info)
            pred = render.squeeze(0)  # [H, W, 3] (a view; render[0]'s backward fills a zero image)
            gt = images[vi]
            loss, l1, ssim_val = photometric_loss(pred, gt, config.ssim_lambda)
            if config.opacity_reg > 0:
                loss = loss + config.opacity_reg * torch.sigmoid(params["opacities"]).mean()
            loss.backward()
            from radiant.train.adam import step_and_zero_grad  # one native Adam step for all (cached import)
            step_and_zero_grad(optimizers.values(), rows=visible_rows(info["radii"]) if config.visible_adam else None)
            if densifying:
                strategy.step_post_backward(params, optimizers, state.strategy_state, step, info, packed=False)

            with torch.no_grad():
                mse = float(((pred.detach() - gt) ** 2).mean())
            psnr = -10.0 * math.log10(max(mse, 1e-12))
            lv = float(loss.detach())
            loss_avg = lv if loss_avg is None else 0.9 * loss_avg + 0.1 * lv
            psnr_avg = psnr if psnr_avg is None else 0.9 * psnr_avg + 0.1 * psnr
            n = int(len(params["means"]))
            state.history.append({"step": step, "view": view.camera.name, "loss": lv, "l1": float(l1.detach()),
                                  "ssim": float(ssim_val.detach()), "psnr": psnr, "n_gaussians": n,
                                  "sh_degree": sh_deg})
            done = step + 1
            state.step = done
            elapsed = time.perf_counter() - t0
            if ckpt_path is not None and config.checkpoint_every and done % config.checkpoint_every == 0 \
                    and done < sched.total:
                state.seconds = seconds_before + elapsed
                state.cpu_seconds = cpu_before + (time.process_time() - c0)
                state.to_checkpoint(ckpt_path)
            bar.update({"step": step, "total": sched.total, "loss": lv, "loss_avg": loss_avg, "psnr": psnr,
                        "psnr_avg": psnr_avg, "n_gaussians": n, "sh_degree": sh_deg,
                        "steps_per_s": (done - start) / max(elapsed, 1e-9)})
    finally:
        bar.close()
    state.step = end
    state.seconds = seconds_before + (time.perf_counter() - t0)
    state.cpu_seconds = cpu_before + (time.process_time() - c0)
    if ckpt_path is not None:
        state.to_checkpoint(ckpt_path)

    trained = GaussianModel.from_params(params).to("cpu")  # (a CUDA run's model comes back to the CPU)
    stats = {
        "schedule": sched.__dict__,
        "initial_gaussians": len(state.initial_model),
        "final_gaussians": len(trained),
        "densification_events": [list(e) for e in state.events],
        "densification_totals": densification_totals(state.events),
        "checkpoint": str(ckpt_path) if ckpt_path else None,
        "resumed_from_step": start if resume is not None else None,
        "scene_extent": scene_extent,
    }
    return TrainResult(model=trained, steps=end, seconds=state.seconds, cpu_seconds=state.cpu_seconds,
                       history=state.history, stats=stats)
