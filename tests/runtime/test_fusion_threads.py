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


@pytest.mark.parametrize(("epochs", "edge_epochs", "cloud_epochs", "edge", "cloud"),
                         [(None, None, None, 10, "system"), (4, None, None, 4, 4), (4, 7, None, 7, 4),
                          (None, None, 2, 10, 2), (None, 0, 3, 0, 3)])
def test_each_tier_s_epochs(tiny_scene: Path, tiny_system: Path, tmp_path: Path, epochs: int | None,
                            edge_epochs: int | None, cloud_epochs: int | None, edge: int, cloud: int | str) -> None:
    cfg = RunConfig(scene=tiny_scene, system=tiny_system, out=tmp_path / "run", executor="local", epochs=epochs,
                    edge_epochs=edge_epochs, cloud_epochs=cloud_epochs, profile="assumed", progress=False,
                    with_lpips=False)
    pipe = Pipeline(cfg, LocalRunner())
    pipe.prepare()
    assert pipe.settings.edge_epochs() == edge
    assert pipe.settings.cloud_epochs() == (pipe.system.cloud.epochs if cloud == "system" else cloud)


def test_negative_epochs_are_errors(tiny_scene: Path, tiny_system: Path, tmp_path: Path) -> None:
    for name in ("epochs", "edge_epochs", "cloud_epochs"):
        with pytest.raises(ValueError, match=f"{name} must be >= 0"):
            RunConfig(scene=tiny_scene, system=tiny_system, out=tmp_path / "run", **{name: -1})  # type: ignore[arg-type]


def test_the_cloud_fuses_on_all_cores_unless_asked(tiny_system: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Not on torch's count, which a Ray actor's OMP_NUM_THREADS sets to one."""
    import os

    from radiant.aggregate.retrain import AggregateConfig
    from radiant.plan import load_system
    from radiant.runtime.calibration_job import calibration_cloud_threads
    from radiant.runtime.roles.cloud import Cloud, CloudConfig

    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    system = load_system(tiny_system)
    assert Cloud(CloudConfig(system, (0.0, 0.0, 1.0))).config.aggregation.num_threads == 3
    asked = CloudConfig(system, (0.0, 0.0, 1.0), aggregation=AggregateConfig(num_threads=1))
    assert Cloud(asked).config.aggregation.num_threads == 1
    run = RunConfig(scene=Path("s"), system=tiny_system, out=Path("o"), executor="ray")
    assert calibration_cloud_threads(run) == 3  # edges on one core each, the cloud on all
    assert calibration_cloud_threads(RunConfig(scene=Path("s"), system=tiny_system, out=Path("o"),
                                               executor="ray", num_threads=2)) is None
    assert calibration_cloud_threads(RunConfig(scene=Path("s"), system=tiny_system, out=Path("o"))) is None
