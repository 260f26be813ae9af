"""A CPU of a Ray node held for the length of one computation, by a role whose actor holds none.

An edge's actor holds no CPU (it waits for its devices most of its life, and a device's CPU is what
a waiting device queues behind), but its fusion computes. Where it shares a node with devices (a
local instance: every role on this machine), that fusion ran beside the two devices the node's two
CPUs admitted: three processes on two cores. Its CPU time then counted the other processes' evictions
of its caches, and theirs its: three device jobs at once took 9.32 s of CPU for a job that takes
7.88 s alone, and an edge's fusion 37 ms a view beside two devices against 30 ms alone (docs/plan.md,
round sixteen). The emulated time is CPU time, so every figure of such a run was inflated by the host's
sharing, which emulation means to leave out. :func:`cpu_lease` holds ``cpus`` of the node for its block:
an actor that asks for them and does nothing, created on the node and killed at the end; Ray then
starts no further device there until the block ends.

This module imports nothing of torch: a lease actor's process imports it, and only it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class CpuLease:
    """The actor of a lease: its CPUs are held while it lives."""

    def ready(self) -> bool:
        return True


@contextmanager
def cpu_lease(cpus: float, node_id: str) -> Iterator[None]:
    """Hold ``cpus`` of the Ray node ``node_id`` for the block (waits until Ray can give them)."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    actor_cls: Any = ray.remote(CpuLease)
    lease = actor_cls.options(num_cpus=cpus, scheduling_strategy=NodeAffinitySchedulingStrategy(node_id, soft=False),
                              max_restarts=0).remote()
    try:
        ray.get(lease.ready.remote())
        yield
    finally:
        ray.kill(lease, no_restart=True)
