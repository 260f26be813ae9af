"""The device breakdown's near/far split of the test views inside a device's footprint (issue 17)."""

from __future__ import annotations

import numpy as np

from radiant.bench.hierarchy import NEAR_SPACINGS, near_views


def test_near_views_are_those_between_the_devices_own_cameras() -> None:
    line = np.array([[5.0 * i, 0.0, 40.0] for i in range(6)])  # one flight line, 5 m apart
    views = {"between": np.array([12.0, 0.5, 40.0]), "line end": np.array([25.0 + 5.0 * NEAR_SPACINGS - 0.1, 0, 40]),
             "next line back": np.array([-30.0, 0.0, 40.0]), "far side": np.array([10.0, 25.0, 40.0])}
    assert near_views(line, views) == ["between", "line end"]


def test_near_views_needs_two_cameras() -> None:
    assert near_views(np.zeros((1, 3)), {"v": np.zeros(3)}) == []
    assert near_views(np.zeros((0, 3)), {"v": np.zeros(3)}) == []


def test_bench_devices_table_splits_near_and_far(tmp_path) -> None:
    import json

    from radiant.bench.devices import table

    rec = {"name": "sh0", "device": "d1", "images": 3, "gaussians": 10, "inside": ["a", "b", "c"], "near": ["a"],
           "views": {"a": 30.0, "b": 20.0, "c": 22.0}, "views_centralized": {"a": 31.0, "b": 29.0, "c": 29.0},
           "own_psnr": 33.0, "train_s": 1.0, "loadavg_start": 0.5}
    (tmp_path / "sh0").mkdir()
    (tmp_path / "sh0" / "d1.json").write_text(json.dumps(rec))
    row = table(tmp_path).splitlines()[-1]
    assert "| sh0 | d1 | 3 | 10 | 24.00 (30.00 / 21.00) | 29.67 (31.00 / 29.00) | 33.00 |" in row
