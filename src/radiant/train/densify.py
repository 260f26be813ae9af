"""Adaptive density control: gsplat's :class:`~gsplat.strategy.DefaultStrategy` (clone / split by
accumulated screen-space gradient, prune by opacity and size) plus the opacity reset that gsplat
1.5.3 never performs (its test ``step % reset_every == 0 & step > 0`` parses as
``step % reset_every == (0 & step) > 0``, always false)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from gsplat.strategy import DefaultStrategy
from gsplat.strategy.ops import reset_opa
from torch import Tensor

from radiant.gaussians import spatial_order
from radiant.train.adam import Optimiser
from radiant.train.config import TrainConfig


class RadiantDefaultStrategy(DefaultStrategy):
    """gsplat's DefaultStrategy with the opacity reset it means to do, and a log of what it did.

    Reset rule (3DGS / gsplat intent): after step ``s`` with ``0 < s < refine_stop_iter`` and
    ``s % reset_every == 0``, clamp every opacity to ``2·prune_opa`` and zero its Adam moments.
    ``events`` records ``(step, kind, count)`` for kind in clone, split, prune, reset. With
    ``spatial_order`` the Gaussians are put back in Morton order after every refinement
    (:func:`reorder`; the clones and splits come appended at the end).
    """

    def __init__(self, *, spatial_order: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.events: list[list[Any]] = []
        self.spatial_order = spatial_order

    def step_post_backward(self, params, optimizers, state, step, info, packed=False):  # type: ignore[no-untyped-def]
        n_events = len(self.events)
        super().step_post_backward(params, optimizers, state, step, info, packed=packed)
        if self.spatial_order and len(self.events) > n_events:  # a refinement appended and removed rows
            reorder(params, optimizers, state, spatial_order(params["means"]))
        if step < self.refine_stop_iter and step > 0 and step % self.reset_every == 0:
            reset_opa(params=params, optimizers=optimizers, state=state, value=self.prune_opa * 2.0)
            self.events.append([int(step), "reset", int(len(params["opacities"]))])

    @torch.no_grad()
    def _update_state(self, params, state, info, packed=False):  # type: ignore[no-untyped-def]
        """gsplat's running statistics, the same values, for the trainer's one camera on the CPU
        without its boolean-mask indexing (850 us a step at 20k Gaussians, in 60 % of a device's
        steps); anything else is gsplat's own."""
        radii = info["radii"]
        if packed or radii.dim() != 3 or radii.shape[0] != 1 or radii.device.type != "cpu":
            return super()._update_state(params, state, info, packed=packed)
        from radiant.render import visible_rows

        rows = visible_rows(radii)  # gsplat's torch.where((radii > 0).all(-1))[1], ascending
        m2d = info[self.key_for_gradient]
        grads = torch.index_select((m2d.absgrad if self.absgrad else m2d.grad)[0], 0, rows)  # [nnz, 2]
        grads[:, 0] *= info["width"] / 2.0 * info["n_cameras"]
        grads[:, 1] *= info["height"] / 2.0 * info["n_cameras"]
        n = len(next(iter(params.values())))
        for key in ("grad2d", "count"):
            if state[key] is None:
                state[key] = torch.zeros(n, device=grads.device)
        if self.refine_scale2d_stop_iter > 0 and state["radii"] is None:
            state["radii"] = torch.zeros(n, device=grads.device)
        state["grad2d"].index_add_(0, rows, grads.norm(dim=-1))
        state["count"].index_add_(0, rows, torch.ones_like(rows, dtype=torch.float32))
        if self.refine_scale2d_stop_iter > 0:
            r = torch.index_select(radii[0], 0, rows).max(dim=-1).values / float(max(info["width"], info["height"]))
            state["radii"][rows.long()] = torch.maximum(state["radii"][rows.long()], r)

    def _grow_gs(self, params, optimizers, state, step):  # type: ignore[no-untyped-def]
        n_dupli, n_split = super()._grow_gs(params, optimizers, state, step)
        self.events.append([int(step), "clone", int(n_dupli)])
        self.events.append([int(step), "split", int(n_split)])
        return n_dupli, n_split

    def _prune_gs(self, params, optimizers, state, step):  # type: ignore[no-untyped-def]
        n_prune = super()._prune_gs(params, optimizers, state, step)
        self.events.append([int(step), "prune", int(n_prune)])
        return n_prune


@torch.no_grad()
def reorder(params: dict[str, torch.nn.Parameter], optimizers: Mapping[str, Optimiser],
            state: dict[str, Any], perm: Tensor) -> None:
    """Permute the Gaussians (rows) of every parameter, its Adam moments and the densification
    state by ``perm`` [N] (each Gaussian keeps its values, moments and statistics)."""
    for name, old in list(params.items()):
        new = torch.nn.Parameter(old.detach()[perm], requires_grad=old.requires_grad)
        params[name] = new
        opt = optimizers.get(name)
        if opt is None:
            continue
        moments = opt.state.pop(old, {})
        opt.state[new] = {k: (v if k == "step" or not isinstance(v, Tensor) else v[perm]) for k, v in moments.items()}
        for group in opt.param_groups:
            group["params"] = [new if p is old else p for p in group["params"]]
    for key, v in state.items():
        if isinstance(v, Tensor) and v.dim() > 0 and v.shape[0] == perm.shape[0]:
            state[key] = v[perm]


def densification_strategy(config: TrainConfig) -> RadiantDefaultStrategy:
    """The strategy of ``config``'s densification settings and schedule."""
    sched = config.schedule()
    return RadiantDefaultStrategy(
        prune_opa=config.prune_opa, grow_grad2d=config.grow_grad2d, grow_scale3d=config.grow_scale3d,
        prune_scale3d=config.prune_scale3d, absgrad=config.absgrad, refine_start_iter=sched.densify_start,
        refine_stop_iter=sched.densify_stop, reset_every=sched.opacity_reset_every,
        refine_every=sched.densify_every, spatial_order=config.spatial_order)


def densification_totals(events: list[list[Any]]) -> dict[str, int]:
    """Gaussians cloned, split and pruned over ``events``, and the number of opacity resets."""
    counts: dict[str, int] = {"clone": 0, "split": 0, "prune": 0, "reset": 0}
    for _step, kind, k in events:
        counts[kind] += k if kind != "reset" else 1
    return counts
