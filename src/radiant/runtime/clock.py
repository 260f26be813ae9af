"""The latency clock: measured host time and emulated time of every stage, the plan's
prediction beside them, and the end-to-end figure along the pipeline's dependency graph.

Emulation (DESIGN §4): a compute stage's emulated time is ``time / speed`` of the class of
hardware it is modelled on, where ``time`` is the stage's CPU time per thread it computed with
(capped at its wall time; the host time where no CPU time is known), so roles that share this
host's cores in parallel do not look slower than they are; a transfer's is
``bytes / bandwidth + latency``. The graph:

    device n   : T^n = init + train + upload                       (Eqns. 13-16)
    edge m     : T^m = max_{n in m} T^n + aggregate + upload        (Eqns. 5-8)
    cloud      : T   = max_m T^m + aggregate
    end to end : T (the same recursion over host, emulated and predicted figures)

The host figure of the graph is what the run would take if every node had this host to itself
(the local executor runs them one after another; its wall time is reported separately).
"""

from __future__ import annotations

from dataclasses import dataclass, field

FIGURES = ("host_s", "emulated_s", "predicted_s")


def ratio(emulated: float | None, predicted: float | None) -> float | None:
    """emulated / predicted (how far the outcome departed from the plan), None where undefined."""
    if emulated is None or predicted is None or not predicted > 0 or predicted == float("inf"):
        return None
    return float(emulated) / float(predicted)


@dataclass
class Stage:
    host_s: float
    emulated_s: float
    predicted_s: float | None = None
    bytes: int | None = None
    cpu_s: float | None = None

    def as_dict(self) -> dict:
        d: dict = {"host_s": self.host_s, "emulated_s": self.emulated_s, "predicted_s": self.predicted_s,
                   "ratio": ratio(self.emulated_s, self.predicted_s)}
        if self.cpu_s is not None:
            d["cpu_s"] = self.cpu_s
        if self.bytes is not None:
            d["bytes"] = self.bytes
        return d


@dataclass
class Node:
    name: str
    tier: str
    parent: str | None
    speed: float = 1.0
    stages: dict[str, Stage] = field(default_factory=dict)
    predicted_total: float | None = None
    info: dict = field(default_factory=dict)


class LatencyClock:
    """Records stages per node and evaluates the dependency graph."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}
        self.extra: dict[str, float] = {}

    def add_node(self, name: str, tier: str, parent: str | None, speed: float = 1.0,
                 predicted_total: float | None = None, **info) -> None:
        if speed <= 0:
            raise ValueError(f"{tier} {name!r}: speed must be positive, got {speed}")
        self.nodes[name] = Node(name, tier, parent, speed, {}, predicted_total, dict(info))

    def compute(self, node: str, stage: str, host_s: float, predicted_s: float | None = None,
                cpu_s: float | None = None) -> Stage:
        """A compute stage measured on this host: emulated = its time / the node's speed, where its
        time is ``cpu_s`` (CPU time per thread it computed with) when given, else ``host_s``."""
        n = self.nodes[node]
        st = Stage(float(host_s), float(host_s if cpu_s is None else cpu_s) / n.speed, predicted_s,
                   cpu_s=None if cpu_s is None else float(cpu_s))
        n.stages[stage] = st
        return st

    def transfer(self, node: str, stage: str, host_s: float, emulated_s: float, nbytes: int,
                 predicted_s: float | None = None) -> Stage:
        st = Stage(float(host_s), float(emulated_s), predicted_s, int(nbytes))
        self.nodes[node].stages[stage] = st
        return st

    def children(self, name: str | None) -> list[Node]:
        return [n for n in self.nodes.values() if n.parent == name]

    def total(self, name: str, figure: str) -> float | None:
        """Completion time of ``name`` in ``figure`` (host_s / emulated_s / predicted_s):
        the latest child's completion plus the node's own stages."""
        n = self.nodes[name]
        if figure == "predicted_s" and n.predicted_total is not None:
            return n.predicted_total
        kids = self.children(name)
        wait = 0.0
        if kids:
            vals = [self.total(k.name, figure) for k in kids]
            if any(v is None for v in vals):
                return None
            wait = max(v for v in vals if v is not None)
        own = 0.0
        for st in n.stages.values():
            v = getattr(st, figure)
            if v is None:
                return None
            own += v
        return wait + own

    def critical_path(self, name: str, figure: str = "emulated_s") -> list[str]:
        kids = self.children(name)
        if not kids:
            return [name]
        slowest = max(kids, key=lambda k: self.total(k.name, figure) or 0.0)
        return [*self.critical_path(slowest.name, figure), name]

    def root(self) -> str:
        roots = [n.name for n in self.nodes.values() if n.parent is None]
        if len(roots) != 1:
            raise ValueError(f"latency graph must have one root (the cloud), found {roots}")
        return roots[0]

    def as_dict(self) -> dict:
        def node_dict(n: Node) -> dict:
            total = {f: self.total(n.name, f) for f in FIGURES}
            d = {
                "tier": n.tier, "parent": n.parent, "speed": n.speed,
                "stages": {k: v.as_dict() for k, v in n.stages.items()},
                "total": {**total, "ratio": ratio(total["emulated_s"], total["predicted_s"])},
            }
            d.update(n.info)
            return d

        root = self.root()
        e2e = {f: self.total(root, f) for f in FIGURES}
        return {
            "figures": {
                "host_s": "measured on this host (each node as if it had the host to itself)",
                "emulated_s": "modelled hardware: compute (CPU time per thread, else host_s) / class speed, "
                              "transfers bytes / bandwidth + latency",
                "predicted_s": "the plan's prediction (plan.json)",
                "ratio": "emulated_s / predicted_s",
            },
            "devices": {n.name: node_dict(n) for n in self.nodes.values() if n.tier == "device"},
            "edges": {n.name: node_dict(n) for n in self.nodes.values() if n.tier == "edge"},
            "cloud": node_dict(self.nodes[root]),
            "end_to_end": {**e2e, "ratio": ratio(e2e["emulated_s"], e2e["predicted_s"]),
                           "critical_path": self.critical_path(root)},
            **self.extra,
        }
