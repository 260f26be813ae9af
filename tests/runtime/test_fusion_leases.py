"""An edge that shares a node with devices fuses on CPUs it holds (radiant._cpu_lease,
radiant.runtime.cluster.fusion_leases): which edges do, the lease itself on the test cluster, and a
whole run on a local Ray instance, where every role shares the one node."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from radiant.plan.system import load_system
from radiant.runtime.cluster import fusion_leases, placements, resource_name


def node(nid: str, cpus: float, *resources: str) -> dict:
    return {"NodeID": nid, "Alive": True, "Resources": {"CPU": cpus, **{r: 1.0 for r in resources}}}


def roles(system_path: Path) -> tuple[list[str], list[str]]:
    system = load_system(system_path)
    edges = [resource_name("edge", e.name) for e in system.edges]
    devices = [resource_name("device", d.name) for e in system.edges for d in e.devices]
    return edges, devices


def test_edges_on_the_devices_node_hold_their_threads_at_most_its_cpus(tiny_system: Path) -> None:
    edges, devices = roles(tiny_system)
    nodes = [node("one", 2, resource_name("cloud", "cloud"), *edges, *devices)]  # a local instance
    found = placements(load_system(tiny_system), nodes)
    assert fusion_leases(found, nodes, {"ea": 1, "eb": 1}) == {"ea": 1, "eb": 1}
    assert fusion_leases(found, nodes, {"ea": 4, "eb": 2}) == {"ea": 2, "eb": 2}  # no more than the node has


def test_an_edge_on_a_machine_of_its_own_holds_nothing(tiny_system: Path) -> None:
    edges, devices = roles(tiny_system)
    nodes = [node("head", 0, resource_name("cloud", "cloud")), node("edges", 0, *edges), node("devs", 2, *devices)]
    found = placements(load_system(tiny_system), nodes)
    assert fusion_leases(found, nodes, {"ea": 1, "eb": 1}) == {}
    # an edge with CPUs of its own computes alone as well
    nodes[1] = node("edges", 4, *edges)
    assert fusion_leases(placements(load_system(tiny_system), nodes), nodes, {"ea": 1, "eb": 1}) == {}


def test_an_edge_offered_by_a_node_without_devices_too_holds_nothing(tiny_system: Path) -> None:
    """Ray may place it on either node; a lease on the one without devices (or without CPUs) would
    hold what no device waits for, or never be granted."""
    edges, devices = roles(tiny_system)
    nodes = [node("one", 2, resource_name("cloud", "cloud"), *edges, *devices), node("spare", 0, edges[0])]
    found = placements(load_system(tiny_system), nodes)
    assert fusion_leases(found, nodes, {"ea": 1, "eb": 1}) == {"eb": 1}


def available_cpus(expected: float, timeout: float = 20.0) -> float:
    """The cluster's available CPUs once they read ``expected`` (Ray's view lags a change), else the last reading."""
    import ray

    deadline = time.time() + timeout
    while True:
        now = float(ray.available_resources().get("CPU", 0.0))
        if now == expected or time.time() > deadline:
            return now
        time.sleep(0.1)


@pytest.mark.slow
def test_a_lease_holds_a_cpu_of_its_node_for_its_block_only(ray_cluster) -> None:
    import ray

    from radiant._cpu_lease import cpu_lease

    target = next(n["NodeID"] for n in ray.nodes()
                  if n["Alive"] and n["Resources"].get(resource_name("device", "ea-d0")))
    total = float(ray.cluster_resources().get("CPU", 0.0))
    assert available_cpus(total) == total  # nothing else holds one
    with cpu_lease(1, target):
        assert available_cpus(total - 1) == total - 1
    assert available_cpus(total) == total


def radiant_command() -> str:
    return str(Path(sys.executable).parent / "radiant")


@pytest.mark.slow
def test_a_run_on_its_own_ray_instance_fuses_each_edge_on_a_held_cpu(tiny_scene: Path, tiny_system: Path,
                                                                     tmp_path: Path) -> None:
    """Every role on one node: each edge holds one CPU while it fuses, and the run completes (a lease
    that waited on the devices' CPUs for ever would hang it)."""
    out = tmp_path / "run"
    cmd = [radiant_command(), "run", "--scene", str(tiny_scene), "--system", str(tiny_system), "--out", str(out),
           "--executor", "ray", "--iters", "40", "--epochs", "1", "--no-lpips", "--no-progress", "--threads", "1",
           "--profile", "assumed"]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # its own local instance
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    latency = json.loads((out / "latency.json").read_text())
    assert latency["edge_fusion_cpus"] == {"ea": 1, "eb": 1}
    assert all(e["stages"]["aggregate"]["emulated_s"] > 0 for e in latency["edges"].values())
    assert "CPU(s) held for the fusion" in (out / "report.md").read_text()
