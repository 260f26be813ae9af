"""The trainer's state: everything its loop carries from one step to the next.

A :class:`TrainState` holds the parameters, their Adam optimisers, the densification state and
log, the view order (permutation, position, generator), the background generator, the step,
the history and the time spent, plus what identifies the run (configuration, scene extent,
initial model, fingerprint of model and views). It starts :meth:`~TrainState.fresh` or
:meth:`~TrainState.from_checkpoint`, and :meth:`~TrainState.to_checkpoint` writes it, so that a
resumed run ends with the same model as an uninterrupted one (bit-exact on one thread).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from radiant.gaussians import GaussianModel, spatial_order
from radiant.train.adam import CpuAdam, Optimiser
from radiant.train.checkpoint import (
    CheckpointError,
    capture_global_rng,
    load_checkpoint,
    model_digest,
    restore_global_rng,
    save_checkpoint,
    seeded_global_rng,
    views_digest,
)
from radiant.train.config import RUNTIME_ONLY_FIELDS, TrainConfig, training_device
from radiant.train.densify import densification_strategy

if TYPE_CHECKING:
    from radiant.train.trainer import TrainView

PARAM_ORDER = ("means", "scales", "quats", "opacities", "sh0", "shN")


def make_optimizers(params: torch.nn.ParameterDict, config: TrainConfig, extent: float) -> dict[str, Optimiser]:
    """One Adam per parameter group at ``config``'s learning rates (positions × ``extent``): a
    :class:`~radiant.train.adam.CpuAdam` on the CPU, torch's elsewhere (gsplat on CUDA)."""
    lrs = {
        "means": config.means_lr * extent,
        "scales": config.scales_lr,
        "quats": config.quats_lr,
        "opacities": config.opacities_lr,
        "sh0": config.sh0_lr,
        "shN": config.shN_lr_value,
    }
    # torch's own Adam costs every process 2.3 s of importing torch._dynamo (adam.CpuAdam)
    on_cpu = all(p.device.type == "cpu" and p.dtype is torch.float32 for p in params.values())

    def adam(name: str) -> Optimiser:
        groups = [{"params": [params[name]], "lr": lrs[name], "name": name}]
        return CpuAdam(groups, eps=1e-15) if on_cpu else torch.optim.Adam(groups, eps=1e-15, fused=True)

    return {name: adam(name) for name in PARAM_ORDER}


def run_fingerprint(model: GaussianModel, views: Sequence[TrainView], config: TrainConfig,
                    extent: float) -> dict[str, Any]:
    """What a resume must match: the configuration (less runtime-only fields), initial model, views, extent."""
    cfg = {k: v for k, v in config.to_dict().items() if k not in RUNTIME_ONLY_FIELDS}
    return {
        "config": json.dumps(cfg, sort_keys=True),
        "model": model_digest(model.tensors()),
        "n_gaussians": len(model),
        "views": views_digest(views),
        "n_views": len(views),
        "extent": float(extent),
    }


def check_fingerprint(path: Path, saved: dict[str, Any], now: dict[str, Any]) -> None:
    """:class:`CheckpointError` naming ``path`` and what differs if ``saved`` is not this run's."""
    if saved["config"] != now["config"]:
        a, b = json.loads(saved["config"]), json.loads(now["config"])
        # a field added since the checkpoint was written ran as its default does (a new field's
        # default keeps the older behaviour), so a checkpoint of an older version resumes
        defaults = json.loads(json.dumps({k: v for k, v in TrainConfig().to_dict().items()
                                          if k not in RUNTIME_ONLY_FIELDS}))
        a = {**{k: v for k, v in defaults.items() if k not in a}, **a}
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        if diff:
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


@dataclass
class TrainState:
    """The optimisation loop's state (see the module docstring); the loop mutates it in place."""

    config: TrainConfig
    scene_extent: float
    initial_model: GaussianModel
    """The model the run started from (CPU, at ``config.sh_degree``)."""
    fingerprint: dict[str, Any]
    params: torch.nn.ParameterDict
    """On :func:`~radiant.train.config.training_device` (the CPU, or CUDA with the gsplat backend)."""
    optimizers: dict[str, Optimiser]
    strategy_state: dict[str, Any]
    """gsplat's densification state (accumulated gradients and counts)."""
    events: list[list[Any]]
    """Densification log, ``[step, kind, count]`` (the strategy appends to this list)."""
    order_rng: np.random.Generator
    """Draws each epoch's view permutation."""
    background_rng: torch.Generator
    """Draws the random backgrounds."""
    order: list[int]
    order_pos: int
    step: int
    """Steps done."""
    history: list[dict[str, Any]]
    seconds: float
    """Loop wall time so far (summed over resumed segments)."""
    global_rng: dict[str, Any]
    """The torch / numpy / python global RNG states the loop starts from (libraries such as gsplat
    draw from the globals): seeded from ``config.seed`` when fresh, saved ones when loaded."""
    cpu_seconds: float = 0.0
    """The process's CPU time in the loop so far (summed over resumed segments, every thread): what a
    resumed device reports as its training's compute (radiant.runtime.roles)."""
    _installed: bool = field(default=False, init=False, repr=False)

    @classmethod
    def fresh(cls, model: GaussianModel, views: Sequence[TrainView], config: TrainConfig, *,
              scene_extent: float) -> TrainState:
        """Step 0 of a run of ``config`` from ``model`` on ``views``."""
        initial = model.detach().to("cpu").with_sh_degree(config.sh_degree)
        start = initial.select(spatial_order(initial.means)) if config.spatial_order else initial
        params = start.to(training_device(config)).as_params()
        return cls(
            config=config, scene_extent=scene_extent, initial_model=initial,
            fingerprint=run_fingerprint(initial, views, config, scene_extent),
            params=params, optimizers=make_optimizers(params, config, scene_extent),
            strategy_state=densification_strategy(config).initialize_state(scene_scale=scene_extent),
            events=[], order_rng=np.random.default_rng(config.seed),
            background_rng=torch.Generator().manual_seed(config.seed),
            order=[], order_pos=0, step=0, history=[], seconds=0.0, global_rng=seeded_global_rng(config.seed))

    @classmethod
    def from_checkpoint(cls, path: Path | str) -> TrainState:
        """The state saved in checkpoint ``path`` (a file, or its folder); :class:`CheckpointError`
        if it is missing, unreadable or not a Radiant checkpoint."""
        data = load_checkpoint(path)
        try:
            config = TrainConfig.from_dict(json.loads(data["config"]))
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint holds an unusable configuration: {exc}") from None
        extent = float(data["fingerprint"]["extent"])
        device = training_device(config)
        params = torch.nn.ParameterDict({k: torch.nn.Parameter(data["params"][k].clone().to(device))
                                         for k in PARAM_ORDER})
        optimizers = make_optimizers(params, config, extent)
        for name in PARAM_ORDER:
            optimizers[name].load_state_dict(data["optimizers"][name])  # (torch's moves the moments to the parameter's device)
        strategy_state = {k: v.to(device) if isinstance(v, torch.Tensor) else v
                          for k, v in data["strategy_state"].items()}
        rng = data["rng"]
        order_rng = np.random.default_rng()
        order_rng.bit_generator.state = rng["order"]
        background_rng = torch.Generator()
        background_rng.set_state(rng["background"])
        return cls(
            config=config, scene_extent=extent, initial_model=GaussianModel(**data["initial_model"]),
            fingerprint=data["fingerprint"], params=params, optimizers=optimizers,
            strategy_state=strategy_state, events=[list(e) for e in data["strategy_events"]],
            order_rng=order_rng, background_rng=background_rng,
            order=[int(i) for i in data["order"]], order_pos=int(data["order_pos"]), step=int(data["step"]),
            history=list(data["history"]), seconds=float(data["seconds"]),
            global_rng={k: rng[k] for k in ("torch", "numpy", "python")},
            cpu_seconds=float(data.get("cpu_seconds", 0.0)))  # (absent from checkpoints before 2026-12-24)

    def install_global_rng(self) -> None:
        """Set the process's global RNGs to :attr:`global_rng`; from then on they are the state's
        (:meth:`to_checkpoint` saves their current values)."""
        restore_global_rng(self.global_rng)
        self._installed = True

    def to_checkpoint(self, path: Path | str) -> None:
        """Write the state to ``path`` atomically (the global RNGs as they are now once installed)."""
        rng = capture_global_rng() if self._installed else dict(self.global_rng)
        rng["order"] = self.order_rng.bit_generator.state
        rng["background"] = self.background_rng.get_state()
        save_checkpoint(Path(path), {
            "step": self.step,
            "config": self.config.to_json(),
            "params": {k: self.params[k].detach().clone() for k in PARAM_ORDER},
            "optimizers": {k: self.optimizers[k].state_dict() for k in PARAM_ORDER},
            "strategy_state": self.strategy_state,
            "strategy_events": self.events,
            "rng": rng,
            "order": self.order,
            "order_pos": self.order_pos,
            "fingerprint": self.fingerprint,
            "initial_model": self.initial_model.tensors(),
            "history": self.history,
            "seconds": self.seconds,
            "cpu_seconds": self.cpu_seconds,
        })
