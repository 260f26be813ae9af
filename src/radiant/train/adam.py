"""One native Adam step for all of the trainer's optimisers.

The trainer keeps one ``torch.optim.Adam`` per parameter (the densification strategy edits their
state when it clones, splits and prunes). :func:`step_and_zero_grad` applies all their updates in
one native call (``rd_adam_step``: torch's Adam update, elementwise over every tensor, split over
the kernel's threads) on the optimisers' own state tensors, initialised and counted exactly as
torch's ``step`` does, so ``state_dict``, checkpoints and the strategy see what torch would leave;
then it drops the gradients. An optimiser the native update does not cover (not ``Adam``, weight
decay, amsgrad, maximize, a tensor learning rate, a tensor that is not contiguous float32 on
the CPU) takes torch's own ``step``.

``trainable`` (an aggregation's boolean [N] mask of the Gaussians it trains): the gradients of
the other rows are taken as zero (``rd_adam_step_masked``), bit for bit what ``p.grad[~trainable]
= 0`` before the step gives, without writing them; from a fresh optimiser those rows then keep
their values exactly. An optimiser on torch's ``step`` gets its other rows' gradients zeroed.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterable

import torch
from torch import Tensor

from radiant.render import native

_bound: ctypes.CDLL | None = None


def _library() -> ctypes.CDLL:
    global _bound
    if _bound is None:
        lib = native.library()
        p, d = ctypes.c_void_p, ctypes.c_double
        lib.rd_adam_step.argtypes = [ctypes.c_int] + [p] * 7 + [d] * 3
        lib.rd_adam_step.restype = None
        lib.rd_adam_step_masked.argtypes = [ctypes.c_int] + [p] * 7 + [d] * 3 + [ctypes.c_int64, p]
        lib.rd_adam_step_masked.restype = None
        _bound = lib
    return _bound


def _plain_cpu_f32(t: Tensor) -> bool:
    return t.dtype is torch.float32 and t.device.type == "cpu" and t.is_contiguous()


class _Batch:
    """The tensors of one (beta1, beta2, eps) setting, for one native call."""

    def __init__(self) -> None:
        self.tensors: list[list[Tensor]] = [[], [], [], [], []]  # params, grads, exp_avgs, exp_avg_sqs, steps
        self.lrs: list[float] = []

    def run(self, beta1: float, beta2: float, eps: float, trainable: Tensor | None = None) -> None:
        n = len(self.lrs)
        arrays = [(ctypes.c_void_p * n)(*[t.data_ptr() for t in ts]) for ts in self.tensors]
        sizes = (ctypes.c_int64 * n)(*[t.numel() for t in self.tensors[0]])
        lrs = (ctypes.c_double * n)(*self.lrs)
        if trainable is None:
            _library().rd_adam_step(n, *arrays, sizes, lrs, beta1, beta2, eps)
        else:
            _library().rd_adam_step_masked(n, *arrays, sizes, lrs, beta1, beta2, eps, trainable.numel(),
                                           trainable.data_ptr())
        for p in self.tensors[0]:
            p.grad = None  # zero_grad(set_to_none=True)


def _collect(opt: torch.optim.Optimizer, batches: dict[tuple[float, float, float], _Batch]) -> bool:
    """Adds the optimiser's tensors to the batch of its hyper-parameters; False (nothing added) when
    the native update does not cover it."""
    if type(opt) is not torch.optim.Adam:
        return False
    found = []
    for group in opt.param_groups:
        if group["weight_decay"] != 0 or group["amsgrad"] or group["maximize"] or group["differentiable"]:
            return False
        lr, (beta1, beta2) = group["lr"], group["betas"]
        if isinstance(lr, Tensor) or isinstance(beta1, Tensor) or isinstance(beta2, Tensor):
            return False
        for p in group["params"]:
            grad = p.grad
            if grad is None:
                continue
            if grad.is_sparse or not (_plain_cpu_f32(p) and _plain_cpu_f32(grad) and grad.shape == p.shape):
                return False
            state = opt.state[p]
            if state:
                m, v, step = state["exp_avg"], state["exp_avg_sq"], state["step"]
                if not (_plain_cpu_f32(m) and _plain_cpu_f32(v) and m.shape == v.shape == p.shape):
                    return False
                if not (_plain_cpu_f32(step) and step.dim() == 0):
                    return False
            found.append((group, p, grad, state))
    for group, p, grad, state in found:
        if not state:  # as torch.optim.Adam initialises it (a float32 step for fused)
            state["step"] = torch.zeros((), dtype=torch.float32)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        beta1, beta2 = group["betas"]
        batch = batches.setdefault((float(beta1), float(beta2), float(group["eps"])), _Batch())
        for ts, t in zip(
            batch.tensors, (p, grad, state["exp_avg"], state["exp_avg_sq"], state["step"]), strict=True
        ):
            ts.append(t)
        batch.lrs.append(float(group["lr"]))
    return True


@torch.no_grad()
def step_and_zero_grad(optimizers: Iterable[torch.optim.Optimizer], trainable: Tensor | None = None) -> None:
    """``opt.step(); opt.zero_grad(set_to_none=True)`` for every optimiser, the Adam ones natively.

    ``trainable`` (boolean [N], contiguous): the gradients of the rows it leaves out are taken as
    zero; every parameter must then have N rows (the Gaussians)."""
    batches: dict[tuple[float, float, float], _Batch] = {}
    optimizers = list(optimizers)
    if trainable is not None:
        _check_mask(optimizers, trainable)
    for opt in optimizers:
        if not _collect(opt, batches):
            if trainable is not None:
                for group in opt.param_groups:
                    for p in group["params"]:
                        if p.grad is not None:
                            p.grad[~trainable] = 0.0
            opt.step()
            opt.zero_grad(set_to_none=True)
    for (beta1, beta2, eps), batch in batches.items():
        batch.run(beta1, beta2, eps, trainable)


def _check_mask(optimizers: list[torch.optim.Optimizer], trainable: Tensor) -> None:
    if trainable.dtype is not torch.bool or trainable.dim() != 1 or not trainable.is_contiguous() \
            or trainable.device.type != "cpu":
        raise ValueError(f"step_and_zero_grad: trainable must be a contiguous boolean [N] CPU tensor, got "
                         f"{trainable.dtype} {tuple(trainable.shape)}")
    n = trainable.shape[0]
    for opt in optimizers:
        for group in opt.param_groups:
            for p in group["params"]:
                if p.dim() == 0 or p.shape[0] != n:
                    raise ValueError(f"step_and_zero_grad: trainable has {n} rows, a parameter has shape "
                                     f"{tuple(p.shape)}")
