"""A Ray cluster for a system file: the ``ray start`` line of each machine, and which roles have a node.

Every role asks for one unit of the custom resource named after it (``radiant:cloud``,
``radiant:edge:<edge>``, ``radiant:device:<device>``); a machine offers the resources of the roles
it is to run. The cloud's machine is the head and runs ``radiant run --address``.
"""

from __future__ import annotations

import ipaddress
import json
import re
import shlex
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from radiant.plan.system import System

HEAD_PORT = 6379
#: Seconds to wait for a cluster's head to accept a connection before saying it is not there.
PROBE_TIMEOUT_S = 5.0


class ClusterUnreachable(ConnectionError):
    """No Ray head answers at the address given."""


def probe_head(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Raise :class:`ClusterUnreachable` unless something accepts a TCP connection at ``address``
    (``HOST:PORT``; ``auto`` and ``ray://`` client addresses are left to Ray).

    ``ray.init(address=...)`` retries a head that is not there for minutes, and in this Ray version
    it ignores SIGTERM while it does; a connection attempt answers in at most ``timeout`` seconds."""
    if address == "auto" or "://" in address:
        return
    if not address.strip():
        raise ClusterUnreachable("--address is empty: expected HOST:PORT (or auto)")
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or (host.count(":") and not host.startswith("[")):  # a bare IPv6 address
        host, port_text = address, str(HEAD_PORT)
    try:
        port = int(port_text)
    except ValueError:
        raise ClusterUnreachable(f"--address {address}: expected HOST:PORT") from None
    if not 1 <= port <= 65535:
        raise ClusterUnreachable(f"--address {address}: a port is 1..65535 (got {port})")
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=timeout):
            pass
    except OSError as exc:
        raise ClusterUnreachable(f"no Ray cluster answers at {address} ({exc.strerror or exc}); start its head "
                                 f"with the line `radiant cluster commands` prints, or leave out --address "
                                 f"to run on a local instance") from None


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


#: The placeholder `radiant cluster commands` prints when no head address is given.
HEAD_PLACEHOLDER = "HEAD_IP"

_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


def check_head_address(host: str, port: int) -> None:
    """``ValueError`` unless ``host`` is an IP address or a host name (or the placeholder) and
    ``port`` a TCP port."""
    if not 0 < port < 65536:
        raise ValueError(f"--port {port}: a port is 1..65535")
    if host == HEAD_PLACEHOLDER:
        return
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if re.fullmatch(r"[0-9.]+", host) or not _HOSTNAME.match(host):
        raise ValueError(f"--head-ip {host!r}: not an IP address or host name")


def head_address(head_ip: str, port: int) -> str:
    """``HOST:PORT`` for ``ray start --address`` and ``radiant run --address``, an IPv6 host in
    brackets (``[::1]:6379``; ``::1:6379`` reads as another address)."""
    host = f"[{head_ip}]" if ":" in head_ip and not head_ip.startswith("[") else head_ip
    return f"{host}:{port}"


def start_commands(system: System, head_ip: str = HEAD_PLACEHOLDER, port: int = HEAD_PORT,
                   device_cpus: int = 1) -> list[tuple[str, str]]:
    """(machine, shell line) for the cloud (head), every edge and every device; ``ValueError`` for a
    head address, port or CPU count that no ``ray start`` would take (the lines printed are pasted
    on other machines, where a typo would be found one machine at a time)."""
    check_head_address(head_ip, port)
    if device_cpus < 1:
        raise ValueError(f"--device-cpus {device_cpus}: a device offers at least one CPU (it trains on one "
                         "thread by default)")

    def res(r: str) -> str:
        return shlex.quote(json.dumps({r: 1}))

    head = head_address(head_ip, port)
    lines = [("cloud (head)", "RAY_AUTH_MODE=token ray start --head "
              f"--node-ip-address={head_ip} --port={port} --resources={res(resource_name('cloud', 'cloud'))}")]
    for e in system.edges:
        lines.append((f"edge {e.name}", f"RAY_AUTH_MODE=token ray start --address={head} "
                      f"--resources={res(resource_name('edge', e.name))}"))
        for d in e.devices:
            lines.append((f"device {d.name} (edge {e.name}, class {d.cls.name})",
                          f"RAY_AUTH_MODE=token ray start --address={head} --num-cpus={device_cpus} "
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


def node_cpus(nodes: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """The CPUs of each alive node (``ray.nodes()`` entries), by node id."""
    return {str(n.get("NodeID", "?")): float((n.get("Resources") or {}).get("CPU", 0.0)) for n in nodes
            if n.get("Alive", True)}


def too_few_cpus(found: Sequence[Placement], nodes: Sequence[Mapping[str, Any]],
                 threads: Mapping[str, int]) -> list[str]:
    """The devices (of the placements ``found``) none of whose nodes has the CPUs it reserves
    (``threads``: a device actor holds its training threads' CPUs), each said with what its nodes offer."""
    cpus = node_cpus(nodes)
    out = []
    for p in found:
        need = threads.get(p.role)
        if p.tier != "device" or need is None or not p.nodes:
            continue
        most = max(cpus.get(nid, 0.0) for nid in p.nodes)
        if most < need:
            out.append(f"{p.role} needs {need:g}, its node{'s offer' if len(p.nodes) > 1 else ' offers'} {most:g}")
    return out


class NodeWatch:
    """Which roles with unfinished work lost every node offering their resource, said once when
    it happens and once when a node offering it joins again. Ray restarts such a role's actor only
    where its resource is offered, so until a node joins the run waits: without a word it looked
    hung (a device node stopped mid-run: 3 min of silence)."""

    def __init__(self, system: System) -> None:
        self.system = system
        self.lost: set[str] = set()

    def check(self, nodes: Sequence[Mapping[str, Any]], busy: set[str]) -> list[str]:
        """The lines to log for ``nodes`` (``ray.nodes()``) and the roles ``busy`` with a call."""
        lines = []
        for p in placements(self.system, nodes):
            if p.role not in busy:
                continue
            if not p.nodes and p.role not in self.lost:
                self.lost.add(p.role)
                lines.append(f"{p.role}: no node of the cluster offers {p.resource} now (its node left); the run "
                             "waits for one to join (Ctrl-C stops it; the same command again continues it)")
            elif p.nodes and p.role in self.lost:
                self.lost.discard(p.role)
                lines.append(f"{p.role}: a node offering {p.resource} joined; the run goes on")
        return lines


def fusion_leases(found: Sequence[Placement], nodes: Sequence[Mapping[str, Any]],
                  threads: Mapping[str, int]) -> dict[str, int]:
    """The CPUs each edge holds while it fuses (:mod:`radiant._cpu_lease`): its ``threads``, at most
    its node's CPUs, for an edge whose every node (of the placements ``found``) also hosts a device
    and has a CPU; none for the others.

    A device actor holds its CPUs, an edge's none (it waits for its devices most of its life). Where
    an edge shares a machine with devices (every role of a local instance), its fusion otherwise ran
    beside the devices the machine's CPUs admitted: more processes than cores, whose CPU times, the
    emulated times, count each other's cache evictions (docs/plan.md, round sixteen). An edge on a
    machine of its own (a real deployment, or a node of no CPUs) computes alone and holds nothing."""
    cpus = node_cpus(nodes)
    device_nodes = {nid for p in found if p.tier == "device" for nid in p.nodes}
    leases: dict[str, int] = {}
    for p in found:
        if p.tier != "edge" or not p.nodes or not set(p.nodes) <= device_nodes:
            continue
        most = min(cpus.get(nid, 0.0) for nid in p.nodes)
        if most >= 1:
            leases[p.role] = int(min(max(int(threads.get(p.role, 1)), 1), most))
    return leases
