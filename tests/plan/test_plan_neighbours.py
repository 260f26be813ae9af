"""radiant.plan.neighbours against the scipy.spatial.cKDTree queries it replaces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from radiant.plan.neighbours import median_nn_distance, nearest_sites


def _reference_median(xy: np.ndarray, q: np.ndarray) -> float:
    d, _ = cKDTree(xy).query(xy[q], k=2)
    nn = d[:, 1]
    nn = nn[nn > 0]
    return float(np.median(nn)) if nn.size else math.nan


def _layouts() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    strips = np.concatenate([np.stack([np.linspace(0, 2000, 4000), 50.0 * k + rng.normal(0, 1, 4000)], 1)
                             for k in range(5)])
    return [
        ("uniform", rng.uniform(-500, 500, (30000, 2))),
        ("two far clusters", np.concatenate([rng.normal(0, 1, (5000, 2)), rng.normal(1e4, 1, (5000, 2))])),
        ("drone strips", strips),
        ("a line", np.stack([np.linspace(0, 1000, 3000), np.zeros(3000)], 1)),
        ("duplicates", np.round(rng.uniform(0, 10, (2000, 2)))),
        ("three points", rng.uniform(0, 1, (3, 2))),
    ]


@pytest.mark.parametrize("name,xy", _layouts(), ids=[n for n, _ in _layouts()])
def test_median_nn_distance_equals_the_kd_tree(name: str, xy: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    q = rng.choice(xy.shape[0], size=min(xy.shape[0], 5000), replace=False)
    got, want = median_nn_distance(xy, q), _reference_median(xy, q)
    if math.isnan(want):
        assert math.isnan(got)
    else:
        assert got == want


def test_median_nn_distance_of_coincident_points_is_nan() -> None:
    xy = np.zeros((10, 2))
    assert math.isnan(median_nn_distance(xy, np.arange(10)))
    assert math.isnan(median_nn_distance(xy[:1], np.arange(1)))


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 300), seed=st.integers(0, 2**31 - 1), squash=st.floats(1e-6, 1.0),
       dup=st.booleans())
def test_median_nn_distance_property(n: int, seed: int, squash: float, dup: bool) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-100, 100, (n, 2)) * np.array([1.0, squash])
    if dup:
        xy = np.round(xy)
    q = np.arange(n)
    got, want = median_nn_distance(xy, q), _reference_median(xy, q)
    assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, rel=1e-12, abs=0)


@pytest.mark.parametrize("m", [1, 2, 5, 64])
def test_nearest_sites_equals_the_kd_tree(m: int) -> None:
    rng = np.random.default_rng(m)
    sites = rng.uniform(0, 1, (m, 2))
    xy = np.concatenate([rng.uniform(0, 1, (70_000, 2)), sites])  # more than one chunk; ties at 0
    dist, idx = nearest_sites(sites, xy)
    want_d, want_i = cKDTree(sites).query(xy, k=2)
    np.testing.assert_allclose(dist, want_d, rtol=1e-12)
    if m > 1:
        np.testing.assert_array_equal(idx[:, 0], want_i[:, 0])
