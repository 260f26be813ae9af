"""What every role shares: the failure it raises, its CPU clock, its threads, its warm-up and the
fault-injection hook."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from radiant.aggregate.retrain import AggregateConfig
from radiant.aggregate.strategy import FusionMode

Initializer = Callable[..., Any]  # radiant.sfm.initialize_points-compatible


class RoleFailure(RuntimeError):
    """A role cannot do its job (missing images, nothing to fuse...); the message says which role."""


def fault_hook(kind: str, name: str, workdir: Path | None, at_step: int | None) -> Callable[[int], None] | None:
    """A hook that kills this process once, at ``at_step`` (fault injection for tests and demos).
    A marker in ``workdir`` makes the restarted role run through."""
    if at_step is None:
        return None
    if workdir is None:
        raise ValueError(f"fault injection for {kind} {name} needs a run folder")
    marker = workdir / f"fault-injected-{kind}"

    def hook(step: int) -> None:
        if step >= at_step and not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{kind} {name}: killed at step {step}\n")
            os._exit(17)  # a dead worker process, as a crash or an OOM kill would leave it

    return hook


class CpuClock:
    """CPU time of a role's work: the whole process's, every thread of it.

    Not the calling thread's alone, even for a one-thread role: the libraries a role calls compute
    on threads of their own (pycolmap's feature extraction and matching ran a quarter of a device's
    SfM CPU time off the calling thread, measured), and that work would queue on the emulated
    device's cores too; a calibration measures its jobs the same way. What this also counts of a
    Ray worker's own background threads is about 1 % (0.13 s per 10 s, docs/hierarchy.md)."""

    def __init__(self) -> None:  # the latency clock divides it by the role's threads
        self._t0 = time.process_time()

    def seconds(self) -> float:
        return time.process_time() - self._t0


def compute_threads(asked: int | None) -> int:
    """The threads a role computes with (torch's count when not asked)."""
    if asked:
        return int(asked)
    import torch

    return int(torch.get_num_threads())


def warm_up_role(asked_threads: int | None) -> None:
    """Load and run the trainer once on synthetic views (torch, the native kernel, the optimiser;
    ``radiant.train.warmup``) on the role's threads, so that its first task pays no process start-up.
    Every role runs it in a fresh actor process: an edge's first retraining paid ~1.2 s of one-time
    costs in a fusion of 50-120 steps (docs/plan.md, round nine; torch's optimiser imported
    ``torch._dynamo`` then, which ``radiant.train.adam.CpuAdam`` no longer does)."""
    from radiant.train import set_threads
    from radiant.train.warmup import warm_up

    threads = compute_threads(asked_threads)
    set_threads(threads)  # also loads the native kernel
    warm_up(threads)


class FusionConfig(Protocol):
    """What :class:`FusionRole` reads of an edge's or the cloud's config."""

    @property
    def workdir(self) -> Path | None: ...
    @property
    def fusion(self) -> FusionMode: ...
    @property
    def aggregation(self) -> AggregateConfig: ...


class FusionRole:
    """What an edge and the cloud share: their folder in the run, and warming the fusion up."""

    config: FusionConfig

    def _path(self, *parts: str) -> Path | None:
        return None if self.config.workdir is None else Path(self.config.workdir, *parts)

    def prepare(self) -> None:
        """Warm the fusion's software before models arrive (:func:`warm_up_role`); a merge needs none."""
        if self.config.fusion == "aggregate":
            warm_up_role(self.config.aggregation.num_threads)
