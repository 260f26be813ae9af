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

``rows`` (ascending int32 row indices, e.g. the Gaussians the step's view saw): only those rows are
updated (``rd_adam_step_rows``); every other row keeps its parameter and both moments untouched.
That is gsplat's ``SelectiveAdam`` (Taming 3DGS's sparse update), not torch's Adam: the dense update
would decay the other rows' moments and keep moving them by their momentum. Every tensor's step
count still advances, as gsplat's does. An optimiser on torch's ``step`` gets the same selective
update in tensor operations (:func:`_selective_step`).

:class:`CpuAdam` holds what the trainer uses of ``torch.optim.Adam`` on the CPU (its groups, its
state, its ``state_dict`` in torch's format) without torch's optimiser machinery: constructing a
torch optimiser imports ``torch._dynamo`` (``Optimizer.add_param_group`` is wrapped by
``torch._disable_dynamo``), 2.3 s of CPU in every process that trains (torch 2.15, the 2-core AMD
EPYC), and nothing of torch's optimiser besides its state runs on the CPU path.
"""

from __future__ import annotations

import ctypes
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import Tensor

from radiant.render import native_library

_bound: ctypes.CDLL | None = None


def _library() -> ctypes.CDLL:
    global _bound
    if _bound is None:
        lib = native_library.library()
        p, d = ctypes.c_void_p, ctypes.c_double
        lib.rd_adam_step.argtypes = [ctypes.c_int] + [p] * 7 + [d] * 3
        lib.rd_adam_step.restype = None
        lib.rd_adam_step_masked.argtypes = [ctypes.c_int] + [p] * 7 + [d] * 3 + [ctypes.c_int64, p]
        lib.rd_adam_step_masked.restype = None
        lib.rd_adam_step_rows.argtypes = [ctypes.c_int] + [p] * 7 + [d] * 3 + [ctypes.c_int64, ctypes.c_int64, p]
        lib.rd_adam_step_rows.restype = None
        _bound = lib
    return _bound


def _plain_cpu_f32(t: Tensor) -> bool:
    return t.dtype is torch.float32 and t.device.type == "cpu" and t.is_contiguous()


class CpuAdam:
    """``torch.optim.Adam(groups, lr=..., betas=..., eps=..., fused=True)`` as the trainer uses it on
    the CPU: ``param_groups`` (learning rates edited as it trains), ``state[p]`` with ``step``
    (a float32 scalar tensor), ``exp_avg`` and ``exp_avg_sq`` (edited by densification), and
    ``state_dict()`` / ``load_state_dict()`` in torch's format, so a checkpoint written by either
    loads into the other. :func:`step_and_zero_grad` steps it natively, as it steps torch's Adam;
    :meth:`step` is torch's update in plain tensor operations, for tensors the native step does
    not cover."""

    #: A torch Adam group's settings, as ``torch.optim.Adam`` lists them in its ``state_dict``.
    DEFAULTS: Mapping[str, Any] = {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0,
                                   "amsgrad": False, "maximize": False, "foreach": None, "capturable": False,
                                   "differentiable": False, "fused": True, "decoupled_weight_decay": False}

    def __init__(self, groups: Iterable[Mapping[str, Any]], *, lr: float = 1e-3,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        base = {**self.DEFAULTS, "lr": lr, "betas": betas, "eps": eps}
        self.param_groups: list[dict[str, Any]] = []
        for g in groups:
            group = {**base, **g, "params": list(g["params"])}
            if not group["params"]:
                raise ValueError("CpuAdam: a parameter group without parameters")
            if group["weight_decay"] != 0 or group["amsgrad"] or group["maximize"]:
                raise ValueError("CpuAdam: no weight decay, amsgrad or maximize (torch.optim.Adam has them)")
            self.param_groups.append(group)
        if not self.param_groups:
            raise ValueError("CpuAdam: no parameter groups")
        self.state: defaultdict[Tensor, dict[str, Tensor]] = defaultdict(dict)

    def state_dict(self) -> dict[str, Any]:
        """torch's ``Optimizer.state_dict()``: the state keyed by each parameter's index in the groups."""
        index: dict[int, int] = {}
        groups = []
        for g in self.param_groups:
            ids = [index.setdefault(id(p), len(index)) for p in g["params"]]
            groups.append({**{k: v for k, v in g.items() if k != "params"}, "params": ids})
        state = {index[id(p)]: dict(s) for p, s in self.state.items() if id(p) in index and s}
        return {"state": state, "param_groups": groups}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """torch's ``Optimizer.load_state_dict``: the groups' settings and the state of each
        parameter, matched by its index; the moments on the parameter's device and dtype."""
        groups = state_dict["param_groups"]
        if len(groups) != len(self.param_groups) or any(
                len(a["params"]) != len(b["params"]) for a, b in zip(groups, self.param_groups, strict=True)):
            raise ValueError("loaded state dict has a different number of parameter groups or parameters")
        by_index = {i: p for g, saved in zip(self.param_groups, groups, strict=True)
                    for i, p in zip(saved["params"], g["params"], strict=True)}
        self.state = defaultdict(dict)
        for i, s in state_dict["state"].items():
            p = by_index[int(i)]
            self.state[p] = {k: (v.detach().to(torch.float32).clone() if k == "step"
                                 else v.detach().to(device=p.device, dtype=p.dtype).clone())
                             for k, v in s.items()}
        for g, saved in zip(self.param_groups, groups, strict=True):
            g.update({k: v for k, v in saved.items() if k != "params"})

    @torch.no_grad()
    def step(self) -> None:
        """torch's Adam update of every parameter with a gradient (no weight decay, amsgrad or maximize)."""
        for g in self.param_groups:
            for p in g["params"]:
                if p.grad is not None:
                    _adam_update(p, self.state[p], g["lr"], g["betas"], g["eps"])

    def zero_grad(self, set_to_none: bool = True) -> None:
        for g in self.param_groups:
            for p in g["params"]:
                if set_to_none:
                    p.grad = None
                elif p.grad is not None:
                    p.grad.zero_()


#: An optimiser :func:`step_and_zero_grad` steps.
Optimiser = torch.optim.Optimizer | CpuAdam


class _Batch:
    """The tensors of one (beta1, beta2, eps) setting, for one native call."""

    def __init__(self) -> None:
        self.tensors: list[list[Tensor]] = [[], [], [], [], []]  # params, grads, exp_avgs, exp_avg_sqs, steps
        self.lrs: list[float] = []

    def run(self, beta1: float, beta2: float, eps: float, trainable: Tensor | None = None,
            rows: Tensor | None = None, n_total: int = 0) -> None:
        n = len(self.lrs)
        arrays = [(ctypes.c_void_p * n)(*[t.data_ptr() for t in ts]) for ts in self.tensors]
        sizes = (ctypes.c_int64 * n)(*[t.numel() for t in self.tensors[0]])
        lrs = (ctypes.c_double * n)(*self.lrs)
        if rows is not None:
            rows = rows.cpu()  # the native update's tensors are on the CPU, so are the rows it was given
            _library().rd_adam_step_rows(n, *arrays, sizes, lrs, beta1, beta2, eps, n_total, rows.numel(),
                                         rows.data_ptr())
        elif trainable is None:
            _library().rd_adam_step(n, *arrays, sizes, lrs, beta1, beta2, eps)
        else:
            _library().rd_adam_step_masked(n, *arrays, sizes, lrs, beta1, beta2, eps, trainable.numel(),
                                           trainable.data_ptr())
        for p in self.tensors[0]:
            p.grad = None  # zero_grad(set_to_none=True)


def _collect(opt: Optimiser, batches: dict[tuple[float, float, float], _Batch]) -> bool:
    """Adds the optimiser's tensors to the batch of its hyper-parameters; False (nothing added) when
    the native update does not cover it."""
    if type(opt) is not torch.optim.Adam and not isinstance(opt, CpuAdam):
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
def step_and_zero_grad(optimizers: Iterable[Optimiser], trainable: Tensor | None = None,
                       rows: Tensor | None = None) -> None:
    """``opt.step(); opt.zero_grad(set_to_none=True)`` for every optimiser, the Adam ones natively.

    ``trainable`` (boolean [N], contiguous): the gradients of the rows it leaves out are taken as
    zero; every parameter must then have N rows (the Gaussians). ``rows`` (int32 [R], ascending,
    contiguous; not with ``trainable``): only those rows are updated, the selective update of the
    module docstring; every parameter must have N rows."""
    batches: dict[tuple[float, float, float], _Batch] = {}
    optimizers = list(optimizers)
    if trainable is not None and rows is not None:
        raise ValueError("step_and_zero_grad: give trainable or rows, not both")
    if trainable is not None:
        _check_mask(optimizers, trainable)
    n_total = _check_rows(optimizers, rows) if rows is not None else 0
    for opt in optimizers:
        if not _collect(opt, batches):
            if rows is not None:
                _selective_step(opt, rows.long())
                opt.zero_grad(set_to_none=True)
                continue  # (_selective_step refuses an optimiser that is not plain Adam)
            if trainable is not None:
                for group in opt.param_groups:
                    for p in group["params"]:
                        if p.grad is not None:
                            p.grad[~trainable] = 0.0
            opt.step()
            opt.zero_grad(set_to_none=True)
    for (beta1, beta2, eps), batch in batches.items():
        batch.run(beta1, beta2, eps, trainable, rows, n_total)


def _rows_of(optimizers: list[Optimiser]) -> int:
    """The row count every parameter shares (a ValueError otherwise)."""
    n = None
    for opt in optimizers:
        for group in opt.param_groups:
            for p in group["params"]:
                if p.dim() == 0 or (n is not None and p.shape[0] != n):
                    raise ValueError(f"step_and_zero_grad: the parameters do not share a row count "
                                     f"({n} and {tuple(p.shape)})")
                n = int(p.shape[0])
    return n or 0


def _check_rows(optimizers: list[Optimiser], rows: Tensor) -> int:
    if rows.dtype is not torch.int32 or rows.dim() != 1 or not rows.is_contiguous():
        raise ValueError(f"step_and_zero_grad: rows must be a contiguous int32 [R] tensor, got "
                         f"{rows.dtype} {tuple(rows.shape)}")
    n = _rows_of(optimizers)
    if rows.numel() and (int(rows[0]) < 0 or int(rows[-1]) >= n or not bool((rows[1:] > rows[:-1]).all())):
        raise ValueError(f"step_and_zero_grad: rows must be ascending, distinct and in [0, {n})")
    return n


@torch.no_grad()
def _selective_step(opt: Optimiser, rows: Tensor) -> None:
    """The selective update (module docstring) in tensor operations, for an optimiser the native
    step does not cover (a GPU tensor, say); torch's Adam formula on the listed rows only."""
    if type(opt) is not torch.optim.Adam and not isinstance(opt, CpuAdam):
        raise ValueError(f"step_and_zero_grad: rows= updates Adam optimisers only, got {type(opt).__name__}")
    for g in opt.param_groups:
        if g["weight_decay"] != 0 or g["amsgrad"] or g["maximize"]:
            raise ValueError("step_and_zero_grad: rows= updates plain Adam only (no weight decay, amsgrad or maximize)")
        for p in g["params"]:
            if p.grad is not None:
                _adam_update(p, opt.state[p], g["lr"], g["betas"], g["eps"], rows.to(p.device))


@torch.no_grad()
def _adam_update(p: Tensor, s: dict[str, Tensor], lr: float, betas: tuple[float, float], eps: float,
                 rows: Tensor | None = None) -> None:
    """torch's Adam update of ``p`` from ``p.grad`` and its state ``s`` (initialised as torch does),
    in tensor operations; with ``rows``, of those rows only (the others untouched)."""
    if not s:
        s["step"] = torch.zeros((), dtype=torch.float32)
        s["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        s["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    s["step"] += 1
    t, (beta1, beta2) = float(s["step"]), betas
    grad = p.grad
    assert grad is not None
    if rows is None:
        m, v, q = s["exp_avg"], s["exp_avg_sq"], p
    else:
        grad, m, v, q = grad[rows], s["exp_avg"][rows], s["exp_avg_sq"][rows], p[rows]
    m.lerp_(grad, 1 - beta1)
    v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
    q.addcdiv_(m, (v.sqrt() / math.sqrt(1 - beta2 ** t)).add_(eps), value=-lr / (1 - beta1 ** t))
    if rows is not None:
        s["exp_avg"][rows], s["exp_avg_sq"][rows], p[rows] = m, v, q


def _check_mask(optimizers: list[Optimiser], trainable: Tensor) -> None:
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
