"""radiant.train.warmup: a throw-away training job on synthetic views, nothing written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from radiant.train.warmup import warm_up


def test_warm_up_trains_on_synthetic_views_and_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    seconds = warm_up(1, steps=2)
    assert seconds > 0.0
    assert os.listdir(tmp_path) == []


def test_warm_up_rejects_no_steps() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        warm_up(1, steps=0)
