"""The runtime tests' Ray fixtures (the tiny scene and system are the suite's: tests/conftest.py)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

import pytest

# Every Ray instance the tests start listens on loopback only (read when ray is first imported).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
# Runs calibrate their cost profile by default: the tests keep theirs out of the user's cache.
os.environ.setdefault("RADIANT_PROFILE_CACHE", tempfile.mkdtemp(prefix="radiant-test-profiles-"))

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
