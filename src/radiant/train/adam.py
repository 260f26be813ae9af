"""One native Adam step for all of the trainer's optimisers.

The trainer keeps one ``torch.optim.Adam`` per parameter (the densification strategy edits their
state when it clones, splits and prunes). :func:`step_and_zero_grad` applies all their updates in
one native call (``rd_adam_step``: torch's Adam update, elementwise over every tensor, split over
the kernel's threads) on the optimisers' own state tensors, initialised and counted exactly as
torch's ``step`` does, so ``state_dict``, checkpoints and the strategy see what torch would leave;
then it drops the gradients. An optimiser the native update does not cover (not ``Adam``, weight
decay, amsgrad, maximize, a tensor learning rate, a tensor that is not contiguous float32 on
the CPU) takes torch's own ``step``.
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
        _bound = lib
    return _bound


def _plain_cpu_f32(t: Tensor) -> bool:
    return t.dtype == torch.float32 and t.device.type == "cpu" and t.is_contiguous()


def _native_covers(opt: torch.optim.Optimizer) -> bool:
    if type(opt) is not torch.optim.Adam:
        return False
    for group in opt.param_groups:
        if group["weight_decay"] != 0 or group["amsgrad"] or group["maximize"] or group["differentiable"]:
            return False
        if isinstance(group["lr"], Tensor) or isinstance(group["betas"][0], Tensor):
            return False
        for p in group["params"]:
            if p.grad is None:
                continue
            if not (_plain_cpu_f32(p) and _plain_cpu_f32(p.grad)) or p.grad.is_sparse:
                return False
            state = opt.state[p]
            if state and not all(
                _plain_cpu_f32(state[k]) and state[k].shape == p.shape for k in ("exp_avg", "exp_avg_sq")
            ):
                return False
    return native.is_available()


class _Batch:
    """The tensors of one (beta1, beta2, eps) setting, for one native call."""

    def __init__(self) -> None:
        self.params: list[Tensor] = []
        self.grads: list[Tensor] = []
        self.exp_avgs: list[Tensor] = []
        self.exp_avg_sqs: list[Tensor] = []
        self.lrs: list[float] = []
        self.steps: list[float] = []

    def run(self, beta1: float, beta2: float, eps: float) -> None:
        n = len(self.params)
        arrays = [(ctypes.c_void_p * n)(*[t.data_ptr() for t in ts])
                  for ts in (self.params, self.grads, self.exp_avgs, self.exp_avg_sqs)]  # fmt: skip
        sizes = (ctypes.c_int64 * n)(*[t.numel() for t in self.params])
        lrs = (ctypes.c_double * n)(*self.lrs)
        steps = (ctypes.c_double * n)(*self.steps)
        _library().rd_adam_step(n, *arrays, sizes, lrs, steps, beta1, beta2, eps)


@torch.no_grad()
def step_and_zero_grad(optimizers: Iterable[torch.optim.Optimizer]) -> None:
    """``opt.step(); opt.zero_grad(set_to_none=True)`` for every optimiser, the Adam ones natively."""
    batches: dict[tuple[float, float, float], _Batch] = {}
    done: list[torch.optim.Optimizer] = []
    for opt in optimizers:
        if not _native_covers(opt):
            opt.step()
            opt.zero_grad(set_to_none=True)
            continue
        for group in opt.param_groups:
            beta1, beta2 = (float(b) for b in group["betas"])
            batch = batches.setdefault((beta1, beta2, float(group["eps"])), _Batch())
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = opt.state[p]
                if len(state) == 0:  # as torch.optim.Adam initialises it (a float32 step for fused)
                    state["step"] = torch.zeros((), dtype=torch.float32)
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["step"] += 1
                batch.params.append(p)
                batch.grads.append(p.grad)
                batch.exp_avgs.append(state["exp_avg"])
                batch.exp_avg_sqs.append(state["exp_avg_sq"])
                batch.lrs.append(float(group["lr"]))
                batch.steps.append(float(state["step"]))
        done.append(opt)
    for (beta1, beta2, eps), batch in batches.items():
        batch.run(beta1, beta2, eps)
    for opt in done:
        opt.zero_grad(set_to_none=True)
