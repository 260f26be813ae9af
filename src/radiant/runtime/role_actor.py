"""The Ray actor of a role: a thin shell (Flower's rule: actors are shells over plain classes).

:class:`RoleActor` builds the plain role of ``runtime.roles`` from its config, decodes message
arguments, calls the role's method and encodes message results (:func:`wire_in`,
:func:`wire_out`, which the driver uses on its side of the wire). No role logic lives here; the
runner that places and calls these actors is :mod:`radiant.runtime.ray_runner`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from radiant.runtime.codec import MAGIC
from radiant.runtime.messages import Message, PlanAnswer, decode_message
from radiant.runtime.roles import Cloud, Device, Edge, EdgeOracle, Initializer
from radiant.runtime.transport import Link, Transport


def wire_in(value: Any) -> Any:
    if isinstance(value, bytes | bytearray) and bytes(value[: len(MAGIC)]) == MAGIC:
        return decode_message(value)
    return value


def wire_out(value: Any) -> Any:
    if isinstance(value, Message):
        return value.encode()
    if isinstance(value, list | tuple) and value and all(isinstance(v, Message) for v in value):
        return [v.encode() for v in value]
    return value


class RoleActor:
    """The shell around one role (see the module docstring)."""

    def __init__(self, tier: str, config: Any, initializer: Initializer | None = None) -> None:
        import ray

        self.role: Device | Edge | Cloud
        if tier == "device":
            self.role = Device(config, initializer=initializer)
        elif tier == "edge":
            self.role = Edge(config)
        else:
            self.role = Cloud(config)
        self.role.prepare()  # each actor is a process of its own: warm before its first task
        self.role.node_id = ray.get_runtime_context().get_node_id()

    def node(self) -> str:
        return self.role.node_id

    def pid(self) -> int:
        return os.getpid()

    def call(self, method: str, *args: Any) -> Any:
        return wire_out(getattr(self.role, method)(*[wire_in(a) for a in args]))

    def call_holding(self, cpus: int, method: str, *args: Any) -> Any:
        """:meth:`call` holding ``cpus`` CPUs of this actor's node (``radiant._cpu_lease``)."""
        from radiant._cpu_lease import cpu_lease

        with cpu_lease(cpus, self.role.node_id):
            return self.call(method, *args)

    def plan(self, camera_xy: np.ndarray, edges: Mapping[str, Any], nodes: Mapping[str, str],
             links: Mapping[tuple[str, str], Link]) -> tuple[bytes, list[dict]]:
        """The cloud plans, asking each edge actor through a transport; returns the plan and what was sent."""
        import ray

        transport = Transport(nodes, links)

        def asker(edge: str):
            def ask(q):
                data = q.encode()
                transport.carry("cloud", edge, data)
                return transport.carry(edge, "cloud", ray.get(edges[edge].call.remote("answer", data)), PlanAnswer)
            return ask

        cloud = self.role
        assert isinstance(cloud, Cloud)
        oracles = [EdgeOracle(e.name, asker(e.name)) for e in cloud.config.system.edges]
        plan = cloud.plan(camera_xy, oracles)
        return plan.encode(), [s.as_dict() for s in transport.log]

