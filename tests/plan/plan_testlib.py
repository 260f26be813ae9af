"""Shared builders for the planning tests: random systems, grids and tiling checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely
from hypothesis import strategies as st
from shapely.geometry import box

from radiant.plan import parse_system


def lawnmower(n_side: int = 14, extent: float = 100.0) -> np.ndarray:
    xs = np.linspace(-extent / 2, extent / 2, n_side)
    rows = []
    for r, y in enumerate(np.linspace(-extent / 2, extent / 2, n_side)):
        row = xs if r % 2 == 0 else xs[::-1]
        rows.append(np.stack([row, np.full(n_side, y)], axis=1))
    return np.concatenate(rows)


def system_doc(edges: list[dict[str, Any]], classes: dict[str, Any] | None = None) -> dict[str, Any]:
    return {
        "arp": {"step": "auto", "threshold": 0.05, "max_iterations": 200},
        "cloud": {"fusion": "aggregate", "epochs": 10},
        "classes": classes or {"fast": {"train_s": [5.0, 2.0, 0.01], "init_s": [1.0, 0.2], "model_bytes": [1e5, 1e5],
                                        "max_images": 1000},
                               "slow": {"derive": "fast", "speed": 0.3}},
        "edges": edges,
    }


@st.composite
def random_system(draw: st.DrawFn, max_edges: int = 4, max_devices: int = 3) -> tuple[np.ndarray, Any]:
    """(camera ground positions (N, 2), System) with random heterogeneous classes and caps."""
    n = draw(st.integers(1, 60))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-10.0, 10.0, size=(n, 2))
    if draw(st.booleans()):  # snap to a grid so that cameras fall on Voronoi boundaries
        xy = np.round(xy)
    m = draw(st.integers(1, max_edges))
    n_classes = draw(st.integers(1, 3))
    classes = {}
    for c in range(n_classes):
        classes[f"c{c}"] = {
            "train_s": [draw(st.floats(0, 20)), draw(st.floats(0.1, 5)), draw(st.floats(0, 0.05))],
            "init_s": [draw(st.floats(0, 5)), draw(st.floats(0, 1))],
            "model_bytes": [draw(st.floats(0, 1e6)), draw(st.floats(1e3, 1e6))],
            "max_images": draw(st.one_of(st.none(), st.integers(1, 40))),
        }
    edges = []
    positions = rng.uniform(0.0, 1.0, size=(m, 2))
    for i in range(m):
        k = draw(st.integers(1, max_devices))
        edges.append({
            "name": f"e{i}", "position_frac": positions[i].tolist(), "uplink": draw(st.floats(1e5, 1e7)),
            "aggregate_s": [draw(st.floats(0, 10)), draw(st.floats(0, 1))],
            "devices": [{"name": f"e{i}-d{j}", "class": f"c{draw(st.integers(0, n_classes - 1))}",
                         "uplink": draw(st.floats(1e5, 1e7))} for j in range(k)],
        })
    return xy, parse_system(system_doc(edges, classes), "<random>")


def assert_tiling(regions: list[Any], bounds: tuple[float, float, float, float]) -> None:
    """Regions are disjoint (no overlap of positive area) and their union is the bounds."""
    b = box(*bounds)
    total = sum(r.area for r in regions)
    union = shapely.union_all(regions)
    tol = 1e-7 * b.area
    assert abs(union.area - b.area) <= tol, (union.area, b.area)
    assert abs(total - b.area) <= tol, (total, b.area)  # with the union = bounds: no overlaps
    assert shapely.difference(union, b).area <= tol


def assert_labels_cover(regions: list[Any], labels: np.ndarray, xy: np.ndarray, bounds: Any) -> None:
    extent = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    pts = shapely.points(xy)
    for i, lab in enumerate(labels.tolist()):
        assert shapely.distance(pts[i], regions[lab]) <= 1e-6 * extent, (i, lab)
