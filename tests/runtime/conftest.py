"""A tiny synthetic aerial scene and a tiny two-edge system, shared by the runtime tests."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

# Every Ray instance the tests start listens on loopback only (read when ray is first imported).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
# Runs calibrate their cost profile by default: the tests keep theirs out of the user's cache.
os.environ.setdefault("RADIANT_PROFILE_CACHE", tempfile.mkdtemp(prefix="radiant-test-profiles-"))

TINY_SYSTEM = """
arp: {step: auto, threshold: 0.05, max_iterations: 50}
cloud: {fusion: aggregate, epochs: 1, aggregate_s: [1.0, 0.1]}
classes:
  fast:
    train_s: [5.0, 1.0]
    init_s: [1.0, 0.1]
    model_bytes: [1.0e5, 1.0e4]
  slow: {derive: fast, speed: 0.5}
edges:
  - name: ea
    position_frac: [0.25, 0.5]
    uplink: 1.0e6
    aggregate_s: [1.0, 0.2]
    devices:
      - {name: ea-d0, class: fast, uplink: 5.0e5}
      - {name: ea-d1, class: slow, uplink: 2.5e5}
  - name: eb
    position_frac: [0.75, 0.5]
    uplink: 1.0e6
    aggregate_s: [1.0, 0.2]
    devices:
      - {name: eb-d0, class: fast, uplink: 5.0e5}
"""


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from radiant.data.synth import make_synthetic_scene

    out = tmp_path_factory.mktemp("tiny") / "scene"
    return make_synthetic_scene(out, seed=1, cameras=24, width=48, height=36, points=1500, supersample=1)


@pytest.fixture(scope="session")
def tiny_system(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sys") / "tiny.yaml"
    p.write_text(TINY_SYSTEM)
    return p


#: Which node offers which role's resource in the test cluster (one role per resource, as on a
#: real deployment: the cloud, the edges, and two device machines).
CLUSTER_NODES = [
    {"resources": {"radiant:cloud": 1}, "num_cpus": 0},
    {"resources": {"radiant:edge:ea": 1, "radiant:edge:eb": 1}, "num_cpus": 0},
    {"resources": {"radiant:device:ea-d0": 1, "radiant:device:ea-d1": 1}, "num_cpus": 1},
    {"resources": {"radiant:device:eb-d0": 1}, "num_cpus": 1},
]


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[object]:
    """A multi-node Ray cluster on this machine (head + four worker nodes, 2 CPUs in all), with
    token authentication, started once for the session; the driver is connected to it."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False},
                      enable_token_auth=True)
    for node in CLUSTER_NODES:
        cluster.add_node(**node)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()
