"""Retraining where it matters, for as long as it helps (issue 17).

The paper retrains the whole concatenation on every synthetic view for a fixed E epochs. Here
only the Gaussians a mask marks trainable are optimised (the others keep their values exactly: Adam
takes their gradients as zero, ``step_and_zero_grad(..., trainable)``, so their moments stay zero
and Adam never moves them), on the views given (those that see the trainable ground), and epochs end by a stopping
rule on the synthetic-view loss: after each epoch (one pass over the views in a fresh random
order) the epoch's mean loss is compared with the previous epoch's, and retraining stops once it
fell by less than ``stop_rel`` of it, or at ``max_epochs``. The losses and why it stopped are
returned, so they can be reported.

The learning rates start at ``lr_scale`` times the trainer's late-stage rates and decay
exponentially to ``lr_final_scale`` times them at the last step ``epochs`` allows (8 → 1 by
default): the parts are converged models, but their concatenation is not, and at a constant ×1 the
loss was still falling 2–3 % per epoch after ten epochs; starting higher and ending at the
late-stage rates reaches in four epochs what ten at ×1 did (docs/hierarchy.md, session 13).

Everything else is the paper's retraining (:func:`radiant.aggregate.retrain.retrain_config`):
the Eqn. 4 loss, a fresh Adam, the full SH degree, no densification. The targets are renderings
of models; no image is read.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from radiant._malloc import retain_freed_memory
from radiant.aggregate.retrain import AggregateConfig, retrain_config
from radiant.errors import raise_lost_interrupt
from radiant.gaussians import GaussianModel, spatial_order


@dataclass
class Refinement:
    model: GaussianModel
    epochs: int
    steps: int
    epoch_losses: list[float] = field(default_factory=list)
    """Mean synthetic-view loss of each epoch, in order."""
    stopped: str = "no views"
    """``converged`` (the stopping rule), ``max_epochs``, or ``no views`` / ``nothing trainable``."""
    seconds: float = 0.0
    seen: int = 0
    """Trainable Gaussians some retraining view saw (the others got no gradient and did not move)."""


def refine(model: GaussianModel, views: Sequence, trainable: torch.Tensor, config: AggregateConfig, *,
           scene_extent: float, progress: Callable[[dict], None] | None = None) -> Refinement:
    """Optimise the ``trainable`` [N] Gaussians of ``model`` on ``views`` (``radiant.train.TrainView``s)."""
    from radiant.render import rasterize, visible_rows
    from radiant.train import set_threads
    from radiant.train.adam import step_and_zero_grad
    from radiant.train.losses import photometric_loss
    from radiant.train.state import make_optimizers

    t0 = time.perf_counter()
    trainable = torch.as_tensor(trainable, dtype=torch.bool)
    if not views or config.epochs == 0:
        return Refinement(model.detach(), 0, 0, stopped="no views" if not views else "max_epochs")
    if not bool(trainable.any()):
        return Refinement(model.detach(), 0, 0, stopped="nothing trainable")
    set_threads(config.num_threads)
    retain_freed_memory()  # as the trainer: each step reallocates its gradients, reuse the heap
    tc = retrain_config(config, 1, model.sh_degree)
    # retrained in Morton order (the visible Gaussians' rows together), handed back in the given order
    perm = spatial_order(model.means) if config.spatial_order else None
    if perm is not None:
        model, trainable = model.select(perm), trainable[perm]
    params = model.detach().as_params()
    optimizers = make_optimizers(params, tc, scene_extent)
    trainable_mask = None if bool(trainable.all()) else trainable.contiguous()
    bg = torch.tensor(config.background, dtype=torch.float32)[None]
    cams = [(torch.as_tensor(v.camera.viewmat, dtype=torch.float32)[None],
             torch.as_tensor(v.camera.K, dtype=torch.float32)[None]) for v in views]
    base_lrs = {name: [g["lr"] for g in opt.param_groups] for name, opt in optimizers.items()}
    max_steps = max(config.epochs * len(views) - 1, 1)
    decay = None if config.lr_final_scale is None else config.lr_final_scale / config.lr_scale
    rng = np.random.default_rng(config.seed)
    seen = torch.zeros(len(model), dtype=torch.bool)
    out = Refinement(model, 0, 0)
    out.stopped = "max_epochs"
    step = 0
    for _epoch in range(config.epochs):
        total = 0.0
        for vi in rng.permutation(len(views)):
            raise_lost_interrupt()  # a Ctrl-C the last step's finalisers swallowed (radiant.errors)
            view = views[int(vi)]
            viewmat, K = cams[int(vi)]
            f = 1.0 if decay is None else decay ** (step / max_steps)
            if decay is not None:
                for name, opt in optimizers.items():
                    for g, lr in zip(opt.param_groups, base_lrs[name], strict=True):
                        g["lr"] = lr * f
            render, _alpha, info = rasterize(
                params["means"], params["quats"], torch.exp(params["scales"]), torch.sigmoid(params["opacities"]),
                params["sh0"], viewmat, K, view.camera.width, view.camera.height, sh_degree=model.sh_degree,
                backgrounds=bg, backend=config.backend,  # type: ignore[arg-type]  # validated by rasterize
                sh_rest=params["shN"] if params["shN"].shape[1] > 0 else None)
            in_view = visible_rows(info["radii"])
            seen[in_view.long()] = True
            loss, _l1, _ssim = photometric_loss(render.squeeze(0), view.image, config.ssim_lambda)
            loss.backward()
            if config.adam == "visible":  # the Gaussians the view saw, of those trainable
                rows = in_view if trainable_mask is None else in_view[trainable_mask[in_view.long()]]
                step_and_zero_grad(optimizers.values(), rows=rows)
            else:
                step_and_zero_grad(optimizers.values(), trainable_mask)
            total += float(loss.detach())
            if progress is not None:
                progress({"step": step, "loss": float(loss.detach()), "lr_scale": config.lr_scale * f})
            step += 1
        out.epoch_losses.append(total / len(views))
        out.epochs += 1
        losses = out.epoch_losses
        if config.stop_rel > 0 and len(losses) >= 2 and losses[-2] - losses[-1] < config.stop_rel * losses[-2]:
            out.stopped = "converged"
            break
    out.model = GaussianModel.from_params(params).detach()
    if perm is not None:
        out.model = out.model.select(torch.argsort(perm))
    out.steps = step
    out.seen = int((seen & trainable).sum())
    out.seconds = time.perf_counter() - t0
    return out
