"""Suite-wide settings (caches go into the test session's temporary folder, never the user's home)
and the tiny synthetic aerial scene and two-edge system that the runtime and experiment tests share."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_radiant_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """``$RADIANT_CACHE_DIR`` (undistorted copies of distorted COLMAP scenes) in a temporary folder."""
    previous = os.environ.get("RADIANT_CACHE_DIR")
    os.environ["RADIANT_CACHE_DIR"] = str(tmp_path_factory.mktemp("radiant-cache"))
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("RADIANT_CACHE_DIR", None)
        else:
            os.environ["RADIANT_CACHE_DIR"] = previous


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
