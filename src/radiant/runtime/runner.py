"""How a role's method is called: the one thing two executors differ in.

A :class:`RoleRunner` builds the roles from a :class:`RoleSetup`, calls their methods and carries
messages between them through the one :class:`~radiant.runtime.transport.Transport`. A call
returns a *handle*; a handle may be passed to further calls and sends before it is ready, and
``get`` waits for it. :class:`LocalRunner` computes every call at once in this process (a handle
is the value, or a :class:`Failed` marker); ``runtime.ray_runner.RayRunner`` makes handles Ray
object references, so Ray runs each call as soon as its inputs exist.

Failure semantics are the same in both: a call that raises gives a failed handle; a call or send
given a failed handle fails without running; ``error(h)`` says why.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from radiant.aggregate.strategy import ViewsCache
from radiant.plan.system import System
from radiant.runtime.messages import Message, PlanAnswer, PlanQuery, RegionAssignment, RegionPlan
from radiant.runtime.roles import (
    Cloud,
    CloudConfig,
    Device,
    DeviceConfig,
    Edge,
    EdgeConfig,
    EdgeOracle,
    Initializer,
)
from radiant.runtime.transport import Transport

Handle = Any


@dataclass(frozen=True)
class RoleSetup:
    """The constructor arguments of every role, by role name."""

    devices: Mapping[str, DeviceConfig]
    edges: Mapping[str, EdgeConfig]
    cloud: CloudConfig


class RoleRunner(Protocol):
    transport: Transport

    def check_placement(self, system: System) -> None:
        """Refuse, before any work, a system whose roles this runner has nowhere to run (a Ray
        cluster without a node offering a role's resource, or its CPUs)."""
        ...

    def start(self, setup: RoleSetup, transport: Transport) -> None: ...

    def plan(self, camera_xy: np.ndarray) -> RegionPlan: ...

    def call(self, role: str, method: str, *args: Handle) -> Handle: ...

    def send(self, sender: str, receiver: str, message: Handle) -> Handle: ...

    def get(self, handle: Handle) -> Any: ...

    def error(self, handle: Handle) -> str | None: ...

    def flush(self) -> None:
        """Record every pending send in the transport (the Ray runner records as results arrive)."""
        ...

    def delivered(self, sender: str, receiver: str) -> Message | None:
        """The last message delivered from ``sender`` to ``receiver`` (the receiver's decoded copy)."""
        ...

    def node_ids(self) -> dict[str, str]: ...

    def fusion_cpus(self) -> dict[str, int]:
        """The CPUs each edge holds while it fuses, for the edges that hold any (the Ray runner's
        edges beside devices on one node, :func:`radiant.runtime.cluster.fusion_leases`)."""
        ...

    def restart_fusion(self, setup: RoleSetup, transport: Transport, plan: RegionPlan,
                       assignments: Mapping[str, RegionAssignment]) -> None:
        """Fresh edges and cloud (for fusing the same device results another way)."""
        ...

    def cancel_all(self) -> None: ...

    def shutdown(self) -> None: ...


@dataclass(frozen=True)
class Failed:
    """The handle of a call that raised (or that was given a failed handle)."""

    role: str
    error: str


class LocalRunner:
    """Every role a plain object in this process; a call runs at once, in schedule order."""

    def __init__(self, initializer: Initializer | None = None) -> None:
        self.initializer = initializer
        self.views_cache = ViewsCache()
        self.roles: dict[str, Device | Edge | Cloud] = {}
        self._delivered: dict[tuple[str, str], Message] = {}

    def check_placement(self, system: System) -> None:
        """Every role runs here, in this process."""

    def start(self, setup: RoleSetup, transport: Transport) -> None:
        self.transport = transport
        self.roles = {n: Device(c, initializer=self.initializer) for n, c in setup.devices.items()}
        for device in list(self.roles.values())[:1]:  # once per process: the first device would pay it
            device.prepare()  # type: ignore[union-attr]
        self._fusion_roles(setup)

    def _fusion_roles(self, setup: RoleSetup) -> None:
        self.roles.update({n: Edge(c, views_cache=self.views_cache) for n, c in setup.edges.items()})
        self.roles["cloud"] = Cloud(setup.cloud, views_cache=self.views_cache)

    def restart_fusion(self, setup: RoleSetup, transport: Transport, plan: RegionPlan,
                       assignments: Mapping[str, RegionAssignment]) -> None:
        self.transport = transport
        self._delivered = {}
        self._fusion_roles(setup)
        self.roles["cloud"].adopt_plan(plan)  # type: ignore[union-attr]
        for edge, a in assignments.items():
            self.call(edge, "assign", self.send("cloud", edge, a))

    def plan(self, camera_xy: np.ndarray) -> RegionPlan:
        cloud = self.roles["cloud"]
        assert isinstance(cloud, Cloud)

        def asker(edge: Edge):
            def ask(q: PlanQuery) -> PlanAnswer:
                return self.transport.send(edge.name, "cloud", edge.answer(self.transport.send("cloud", edge.name, q)))
            return ask

        oracles = [EdgeOracle(e.name, asker(self.roles[e.name])) for e in cloud.config.system.edges]  # type: ignore[arg-type]
        return cloud.plan(camera_xy, oracles)

    def call(self, role: str, method: str, *args: Handle) -> Handle:
        bad = next((a for a in args if isinstance(a, Failed)), None)
        if bad is not None:
            return Failed(role, f"{bad.role} failed: {bad.error}")
        try:
            return getattr(self.roles[role], method)(*args)
        except Exception as exc:  # the same semantics as a Ray task that raised
            return Failed(role, f"{type(exc).__name__}: {exc}")

    def send(self, sender: str, receiver: str, message: Handle) -> Handle:
        if isinstance(message, Failed):
            return message
        out = self.transport.send(sender, receiver, message)
        self._delivered[(sender, receiver)] = out
        return out

    def get(self, handle: Handle) -> Any:
        if isinstance(handle, Failed):
            raise RuntimeError(f"{handle.role}: {handle.error}")
        return handle

    def error(self, handle: Handle) -> str | None:
        return handle.error if isinstance(handle, Failed) else None

    def flush(self) -> None:
        return None

    def delivered(self, sender: str, receiver: str) -> Message | None:
        return self._delivered.get((sender, receiver))

    def node_ids(self) -> dict[str, str]:
        return {name: "local" for name in self.roles}

    def fusion_cpus(self) -> dict[str, int]:
        return {}  # one role at a time: a fusion has the process's threads to itself

    def cancel_all(self) -> None:
        return None

    def shutdown(self) -> None:
        self.roles = {}
