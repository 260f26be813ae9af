"""Threads of the fusion roles: under Ray an edge takes one core (devices still train beside it), the
cloud all of its node's (it fuses when every device is done); asked threads hold for every role."""

from __future__ import annotations

from pathlib import Path

import pytest

from radiant.runtime.config import RunConfig
from radiant.runtime.pipeline import Pipeline
from radiant.runtime.runner import LocalRunner


@pytest.mark.parametrize(("executor", "asked", "edge", "cloud"),
                         [("ray", None, 1, None), ("ray", 2, 2, 2), ("local", None, None, None)])
def test_fusion_threads(tiny_scene: Path, tiny_system: Path, tmp_path: Path, executor: str, asked: int | None,
                        edge: int | None, cloud: int | None) -> None:
    cfg = RunConfig(scene=tiny_scene, system=tiny_system, out=tmp_path / "run", executor=executor,  # type: ignore[arg-type]
                    num_threads=asked, profile="assumed", progress=False, with_lpips=False)
    pipe = Pipeline(cfg, LocalRunner())
    pipe.prepare()
    assert pipe.settings.aggregation(1).num_threads == edge
    assert pipe.settings.aggregation(1, tier="cloud").num_threads == cloud
    setup = pipe.settings.role_setup("aggregate", "aggregate", 1, 1, workdirs=False)
    assert setup.cloud.aggregation.num_threads == cloud
    assert all(e.aggregation.num_threads == edge for e in setup.edges.values())
