"""radiant.train.warmup: a throw-away training job on synthetic views, nothing written."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from radiant.train.warmup import warm_up


def test_warm_up_trains_on_synthetic_views_and_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """It runs the real trainer (a spy around it, passing through) for the steps asked on two
    synthetic views and a model comes out; nothing is written, neither here nor in a temporary or
    cache folder."""
    from radiant.train import job

    calls = []
    real = job.train_from_images

    def spy(cams, images, cfg, **kw):  # type: ignore[no-untyped-def]
        res = real(cams, images, cfg, **kw)
        calls.append((cams, images, cfg, res))
        return res

    monkeypatch.setattr(job, "train_from_images", spy)
    for folder in ("work", "tmp", "cache"):
        (tmp_path / folder).mkdir()
    monkeypatch.chdir(tmp_path / "work")
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # (tempfile caches its folder)
    monkeypatch.setenv("RADIANT_CACHE_DIR", str(tmp_path / "cache"))
    seconds = warm_up(1, steps=2)
    assert seconds > 0.0
    ((cams, images, cfg, res),) = calls
    assert len(cams) == len(images) == 2 and all(c.name.startswith("warm-up-") for c in cams)
    assert cfg.iters == 2 and cfg.num_threads == 1
    assert res.result.steps == 2 and len(res.model) > 0
    assert all(os.listdir(tmp_path / folder) == [] for folder in ("work", "tmp", "cache"))


def test_warm_up_rejects_no_steps() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        warm_up(1, steps=0)
