"""A Ray cluster for a system file: the ``ray start`` line of each machine, and which roles have a node.

Every role asks for one unit of the custom resource named after it (``radiant:cloud``,
``radiant:edge:<edge>``, ``radiant:device:<device>``); a machine offers the resources of the roles
it is to run. The cloud's machine is the head and runs ``radiant run --address``.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from radiant.plan.system import System

HEAD_PORT = 6379


def resource_name(tier: str, name: str) -> str:
    """The custom resource a role asks for: ``radiant:cloud``, ``radiant:edge:E``, ``radiant:device:D``."""
    return "radiant:cloud" if tier == "cloud" else f"radiant:{tier}:{name}"


def system_roles(system: System) -> dict[str, tuple[str, str]]:
    """Role name -> (tier, resource), cloud first, then each edge followed by its devices."""
    out = {"cloud": ("cloud", resource_name("cloud", "cloud"))}
    for e in system.edges:
        out[e.name] = ("edge", resource_name("edge", e.name))
        for d in e.devices:
            out[d.name] = ("device", resource_name("device", d.name))
    return out


def start_commands(system: System, head_ip: str = "HEAD_IP", port: int = HEAD_PORT,
                   device_cpus: int = 1) -> list[tuple[str, str]]:
    """(machine, shell line) for the cloud (head), every edge and every device."""
    def res(r: str) -> str:
        return shlex.quote(json.dumps({r: 1}))

    lines = [("cloud (head)", "RAY_AUTH_MODE=token ray start --head "
              f"--node-ip-address={head_ip} --port={port} --resources={res(resource_name('cloud', 'cloud'))}")]
    for e in system.edges:
        lines.append((f"edge {e.name}", f"RAY_AUTH_MODE=token ray start --address={head_ip}:{port} "
                      f"--resources={res(resource_name('edge', e.name))}"))
        for d in e.devices:
            lines.append((f"device {d.name} (edge {e.name}, class {d.cls.name})",
                          f"RAY_AUTH_MODE=token ray start --address={head_ip}:{port} --num-cpus={device_cpus} "
                          f"--resources={res(resource_name('device', d.name))}"))
    return lines


@dataclass(frozen=True)
class Placement:
    role: str
    tier: str
    resource: str
    nodes: tuple[str, ...]
    """Alive nodes that offer the role's resource (empty: the role cannot run)."""


def placements(system: System, nodes: Sequence[Mapping[str, Any]]) -> list[Placement]:
    """Which alive node (``ray.nodes()`` entries) can host each role of ``system``."""
    offered: list[tuple[str, set[str]]] = []
    for n in nodes:
        if n.get("Alive", True):
            res = {k for k, v in (n.get("Resources") or {}).items() if v >= 1}
            offered.append((str(n.get("NodeID", "?")), res))
    return [Placement(role, tier, r, tuple(nid for nid, res in offered if r in res))
            for role, (tier, r) in system_roles(system).items()]
