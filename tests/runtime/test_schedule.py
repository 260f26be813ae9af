"""The short training schedule keeps 3DGS's densification cadence in actual steps."""

from __future__ import annotations

import pytest

from radiant.runtime.config import short_schedule


@pytest.mark.parametrize("scaler", [0.015, 0.05, 0.35])
def test_short_schedule_densifies_every_100_actual_steps(scaler: float) -> None:
    from radiant.train import TrainConfig

    sched = TrainConfig(iters=20_000, steps_scaler=scaler, **short_schedule(20_000, scaler)).schedule()
    assert sched.densify_every == 100
    assert sched.densify_start == round(0.1 * sched.total)
    assert sched.densify_stop == round(0.7 * sched.total)
    assert sched.opacity_reset_every > sched.total  # never resets
