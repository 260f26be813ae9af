from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from plan_testlib import assert_labels_cover, assert_tiling, lawnmower, random_system, system_doc
from shapely.geometry import box

from radiant.plan import InfeasibleSystemError, LocalEdge, load_system, make_plan, parse_system, run_arp
from radiant.plan.arp import voronoi_plan
from radiant.plan.tiling import Tiling

_SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _capacity_ok(xy: np.ndarray, system) -> bool:  # type: ignore[no-untyped-def]
    return sum(LocalEdge(e).capacity() for e in system.edges) >= xy.shape[0]


@_SETTINGS
@given(random_system(), st.sampled_from(["radiant", "even"]))
def test_plan_properties(case, planner: str) -> None:  # type: ignore[no-untyped-def]
    xy, system = case
    if not _capacity_ok(xy, system):
        with pytest.raises(InfeasibleSystemError, match="cannot hold the scene"):
            make_plan(xy, system, planner)
        return
    try:
        plan = make_plan(xy, system, planner, max_iterations=60)
    except ValueError as exc:
        if "same position" in str(exc):  # two random edges on one spot: rejected, by design
            return
        # the even baseline keeps the Voronoi regions, which may overflow an edge's caps
        assert planner == "even" and "can hold" in str(exc), str(exc)
        return
    n = xy.shape[0]
    # every camera in exactly one region and one device
    region_of = np.full(n, -1)
    device_of = np.full(n, -1)
    dev_idx = 0
    for m, e in enumerate(plan.edges):
        assert np.all(region_of[e.cameras] == -1)
        region_of[e.cameras] = m
        got = np.concatenate([d.cameras for d in e.devices]) if e.devices else np.zeros(0, int)
        assert sorted(got.tolist()) == sorted(e.cameras.tolist())
        for d, dev in zip(e.devices, system.edges[m].devices, strict=True):
            assert np.all(device_of[d.cameras] == -1)
            device_of[d.cameras] = dev_idx
            cap = dev.cls.image_cap()
            assert cap is None or d.cameras.size <= cap  # Eqn. 20
            dev_idx += 1
    assert np.all(region_of >= 0) and np.all(device_of >= 0)
    assert_tiling(plan.regions, plan.bounds)
    assert_labels_cover(plan.regions, region_of, xy, plan.bounds)
    if planner == "radiant":
        # never slower than the Voronoi start, and a plan said converged is balanced (ARP measures over
        # the edges its idle rule leaves out, final_imbalance over those given cameras: one camera on
        # two equal edges is balanced by the second and not by the first, so only this way round holds)
        assert plan.edge_times.max() <= plan.start_times.max() * (1 + 1e-12)
        assert not plan.converged or plan.final_imbalance <= system.arp.threshold
        again = make_plan(xy, system, planner, max_iterations=60)
        assert again.imbalance == plan.imbalance
        for a, b in zip(plan.edges, again.edges, strict=True):
            assert np.array_equal(a.cameras, b.cameras)
            for da, db in zip(a.devices, b.devices, strict=True):
                assert np.array_equal(da.cameras, db.cameras)
        assert [r.wkb for r in plan.regions] == [r.wkb for r in again.regions]


@_SETTINGS
@given(random_system(max_edges=5), st.floats(0.05, 3.0))
def test_arp_tiling_and_labels_with_fixed_step(case, step: float) -> None:  # type: ignore[no-untyped-def]
    xy, system = case
    if not _capacity_ok(xy, system):
        return
    oracles = [LocalEdge(e) for e in system.edges]
    res = run_arp(xy, system.edge_positions(xy), oracles, step=step, max_iterations=40)
    assert_tiling(res.regions, res.bounds)
    assert_labels_cover(res.regions, res.labels, xy, res.bounds)
    counts = np.bincount(res.labels, minlength=len(oracles))
    times = np.array([o.completion_time(int(c)) for o, c in zip(oracles, counts, strict=True)])
    np.testing.assert_allclose(times, res.times)
    assert times.max() <= res.start_times.max() * (1 + 1e-12)
    assert len(res.imbalance) == res.iterations + 1


def test_voronoi_start_assigns_nearest_edge() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform(-5, 5, size=(300, 2))
    edges = np.array([[-2.0, -2.0], [2.5, -1.0], [0.0, 3.0]])
    tiling = voronoi_plan(xy, edges)
    dist = np.linalg.norm(xy[:, None, :] - edges[None], axis=2)
    nearest = np.argmin(dist, axis=1)
    clear = np.sort(dist, axis=1)[:, 1] - np.sort(dist, axis=1)[:, 0] > 1e-6
    assert np.array_equal(tiling.labels[clear], nearest[clear])
    assert_tiling(tiling.regions, tiling.bounds_poly.bounds)


def test_infeasible_system_error_is_clear() -> None:
    doc = system_doc([{"name": "e0", "position_frac": [0.5, 0.5], "uplink": 1e7,
                       "devices": [{"name": "d0", "class": "tiny", "uplink": 1e6}]}],
                     {"tiny": {"train_s": [1.0], "init_s": [1.0], "model_bytes": [1.0], "max_images": 10}})
    system = parse_system(doc, "tiny.yaml")
    with pytest.raises(InfeasibleSystemError, match="can take 10 cameras in all.*has 196"):
        make_plan(lawnmower(), system)


@pytest.mark.parametrize("name", ["system1.yaml", "system2.yaml"])
def test_paper_systems_on_a_lawnmower_grid(name: str) -> None:
    """ARP converges below 5 % and beats the even baseline by at least 19 % (paper: 19.3/21.0 %)."""
    with resources.as_file(resources.files("radiant") / "systems" / name) as p:
        system = load_system(p)
    xy = lawnmower(14, 100.0)
    radiant = make_plan(xy, system, "radiant")
    even = make_plan(xy, system, "even")
    assert radiant.converged and radiant.final_imbalance <= 0.05
    assert radiant.predicted_latency <= 0.81 * even.predicted_latency
    assert radiant.imbalance[-1] <= 0.05 and radiant.imbalance[0] > 0.05


@settings(max_examples=40, deadline=None)
@given(random_system(max_edges=1), st.floats(0, 2000), st.integers(0, 80))
def test_target_count_is_the_largest_count_within_the_time(case, t_ref: float, k_now: int) -> None:  # type: ignore[no-untyped-def]
    from radiant.plan.arp import _target_count

    _, system = case
    oracle = LocalEdge(system.edges[0])
    hi = int(min(80, oracle.capacity()))
    got = _target_count(oracle, t_ref, k_now, hi)
    ok = [k for k in range(hi + 1) if oracle.completion_time(k) <= t_ref]
    # T is non-decreasing in k up to the allocation's upload term; compare with the
    # prefix of counts that all meet the time (what a bisection can certify)
    prefix = 0
    while prefix + 1 <= hi and oracle.completion_time(prefix + 1) <= t_ref:
        prefix += 1
    assert oracle.completion_time(got) <= t_ref
    assert got >= prefix and got in ok


class _LinearEdge:
    """An edge whose completion time is ``per_camera * k``, infinite past its cap (none by default)."""

    def __init__(self, name: str, per_camera: float, cap: float = float("inf")) -> None:
        self.name, self.per_camera, self.cap = name, per_camera, cap

    def capacity(self) -> float:
        return self.cap

    def completion_time(self, n_cameras: int) -> float:
        return self.per_camera * n_cameras if n_cameras <= self.cap else float("inf")


def test_the_automatic_step_moves_the_shared_border_by_what_the_count_needs() -> None:
    """Two regions split a 2 x 1 survey at x = 1; the right edge is twice as slow, so balance puts
    the border near x = 4/3. The Newton step spreads the count change over the border that moves
    (the shared line, length 1), not the region's whole outline (length 4, three sides on the
    scene's bounds, which stay put): three moves balance it to the 5 % threshold (the whole
    outline took five)."""
    gx, gy = np.meshgrid((np.arange(80) + 0.5) / 40.0, (np.arange(40) + 0.5) / 40.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    res = run_arp(xy, np.array([[0.5, 0.5], [1.5, 0.5]]), [_LinearEdge("fast", 1.0), _LinearEdge("slow", 2.0)])
    assert res.converged and res.iterations <= 3
    counts = np.bincount(res.labels, minlength=2)
    assert abs(counts[0] / xy.shape[0] - 2 / 3) < 0.03


def test_arp_stops_when_no_better_plan_comes_for_patience_moves() -> None:
    """Three cameras on two equal edges: no split balances them to 5 %, so ARP stops ``patience``
    moves after its best plan instead of running to the cap, and returns that plan."""
    xy = np.array([[0.2, 0.5], [0.5, 0.5], [0.8, 0.5]])
    edges = np.array([[0.25, 0.5], [0.75, 0.5]])
    oracles = [_LinearEdge("a", 1.0), _LinearEdge("b", 1.0)]
    res = run_arp(xy, edges, oracles, max_iterations=400, patience=25)
    assert not res.converged
    assert res.iterations == res.best_iteration + 25 < 400
    assert res.times.max() <= res.start_times.max()
    full = run_arp(xy, edges, oracles, max_iterations=400, patience=10**6)
    assert full.iterations == 400  # without patience it runs to the cap


def test_an_edge_whose_first_camera_is_too_slow_is_left_idle_and_the_others_balance() -> None:
    """The third edge takes longer for one camera than the others for all: ARP empties it, leaves
    it idle (out of the mean and of the imbalance) and balances the two others to the threshold."""
    gx, gy = np.meshgrid((np.arange(60) + 0.5) / 20.0, (np.arange(20) + 0.5) / 20.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    edges = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5]])
    oracles = [_LinearEdge("a", 1.0), _LinearEdge("b", 2.0), _LinearEdge("slow", 5000.0)]
    res = run_arp(xy, edges, oracles)
    counts = np.bincount(res.labels, minlength=3)
    assert counts[2] == 0 and res.converged
    assert abs(counts[0] / counts[1] - 2.0) < 0.25  # the 1:2 speeds balanced
    assert res.imbalance[-1] <= 0.05
    assert_tiling(res.regions, res.bounds)


@pytest.mark.parametrize("seed", range(12))
def test_caps_that_leave_no_slack_are_met(seed: int) -> None:
    """Two edges whose caps add up to exactly the cameras: an overflowing region sheds its overflow
    only, to the neighbour with room, and halves its step after an overshoot. (Aiming at the other
    edge's time and a step that only doubled made the border jump over the feasible split: 4 of
    these 12 layouts ended over a cap.)"""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 61))
    xy = rng.uniform(-10.0, 10.0, size=(n, 2))
    cap0 = int(rng.integers(1, n))
    caps = (cap0, n - cap0)
    edges = rng.uniform(-10.0, 10.0, size=(2, 2))
    oracles = [_LinearEdge("a", float(rng.uniform(0.1, 5.0)), caps[0]),
               _LinearEdge("b", float(rng.uniform(0.1, 5.0)), caps[1])]
    res = run_arp(xy, edges, oracles, max_iterations=60)
    counts = np.bincount(res.labels, minlength=2)
    assert counts[0] <= caps[0] and counts[1] <= caps[1], (counts.tolist(), caps)
    assert np.isfinite(res.times).all()
    assert_tiling(res.regions, res.bounds)


def test_a_shrink_with_receivers_gives_the_strip_to_them_only() -> None:
    """Three strips side by side: the middle one shrinks towards the right one only; with no
    receiver among its neighbours, towards both."""
    gx, gy = np.meshgrid((np.arange(60) + 0.5) / 20.0, (np.arange(20) + 0.5) / 20.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])

    def strips() -> Tiling:
        return Tiling([box(0, 0, 1, 1), box(1, 0, 2, 1), box(2, 0, 3, 1)], xy, (0.0, 0.0, 3.0, 1.0), 1e-9)

    t = strips()
    changed = t.shrink(1, 0.2, {2})
    assert sorted(changed) == [1, 2]
    assert t.counts.tolist() == [400, 320, 480]
    t = strips()
    t.shrink(1, 0.2, {1})  # not a neighbour: both neighbours take their strip
    assert t.counts.tolist() == [480, 240, 480]


_GRID_XY = [[-2, 1], [1, 8], [0, -2], [4, 9], [-5, 0], [1, -8], [-7, 1], [7, -1], [-3, -5], [-6, 5], [-2, -8],
            [-8, -3], [2, -4], [8, -4], [4, -5], [4, -8], [-4, 1], [-9, -4], [-6, 8], [-6, -7], [3, -6], [-4, -6],
            [5, 5], [-9, -4], [1, 3], [6, 1], [8, -3], [8, -1], [-8, 5], [4, 8], [-2, -2], [1, -3], [-2, -4], [-2, 5],
            [2, 1], [-1, -8], [-8, 3], [-3, -7], [-3, -1], [2, -5], [3, -2], [9, -4], [-9, -5], [-8, 4], [8, -7],
            [-5, -5], [2, 0], [4, 9], [-4, -4], [6, -1], [-3, -3], [10, -5], [3, -9], [-4, 0], [3, 0], [-2, 10],
            [-10, 5], [3, 7], [6, -2], [4, -2]]


@pytest.mark.xfail(strict=True, raises=ValueError, reason="known limit (docs/plan.md, shedding): on this integer grid every move across "
                   "the e0/e2 border takes two cameras at once, and caps with no slack need exactly one")
def test_a_degenerate_grid_with_no_slack_is_planned_within_the_caps() -> None:
    """Found by test_plan_properties: 60 cameras on an integer grid, caps 44 + 8 + 8 = 60."""
    classes = {"c0": {"train_s": [0.0, 1.0, 0.0], "init_s": [0.0, 0.0], "model_bytes": [0.0, 132701.0], "max_images": 8},
               "c1": {"train_s": [0.0, 1.0, 0.0], "init_s": [0.0, 1.0], "model_bytes": [0.0, 1000.0], "max_images": 22}}
    edges = [{"name": "e0", "position_frac": [0.7737, 0.1165], "uplink": 1e6, "aggregate_s": [0.0, 0.0],
              "devices": [{"name": "e0-d0", "class": "c1", "uplink": 1e6}, {"name": "e0-d1", "class": "c1", "uplink": 1e6}]},
             {"name": "e1", "position_frac": [0.9417, 0.4195], "uplink": 1e6, "aggregate_s": [0.0, 0.0],
              "devices": [{"name": "e1-d0", "class": "c0", "uplink": 1e6}]},
             {"name": "e2", "position_frac": [0.3122, 0.3118], "uplink": 1e6, "aggregate_s": [0.0, 0.0],
              "devices": [{"name": "e2-d0", "class": "c0", "uplink": 1e6}]}]
    system = parse_system(system_doc(edges, classes), "grid.yaml")
    plan = make_plan(np.array(_GRID_XY, dtype=np.float64), system, "radiant", max_iterations=60)
    assert [e.cameras.size for e in plan.edges] == [44, 8, 8]


def test_crossing_distance_moves_the_border_past_the_cameras_asked_for() -> None:
    """Three strips of a 60 x 20 camera grid (columns 0.05 apart): the distance at which k cameras
    cross region 1's border, grown or shrunk, and a move by it takes exactly those cameras."""
    gx, gy = np.meshgrid((np.arange(60) + 0.5) / 20.0, (np.arange(20) + 0.5) / 20.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])

    def strips() -> Tiling:
        return Tiling([box(0, 0, 1, 1), box(1, 0, 2, 1), box(2, 0, 3, 1)], xy, (0.0, 0.0, 3.0, 1.0), 1e-9)

    t = strips()
    d = t.crossing_distance(1, 40, True, reach=1.0, margin=0.01)  # one column on each side
    assert d is not None and 0.025 < d < 0.0351
    t.grow(1, d, (1.5, 0.5))
    assert t.counts.tolist() == [380, 440, 380]
    t = strips()
    d = t.crossing_distance(1, 80, False, reach=1.0, margin=0.01)  # two columns on each side
    assert d is not None and 0.075 < d < 0.0851
    t.shrink(1, d)
    assert t.counts.tolist() == [440, 320, 440]
    assert strips().crossing_distance(1, 40, True, reach=0.01, margin=0.01) is None  # none within reach


#: Ground positions of a courtyard survey (the 21 training cameras of strecha-herzjesu-P25, metres):
#: a walk along two sides of a square, which leaves most of the scene's bounding box without cameras.
_COURTYARD_XY = [[4.4, -3.8], [5.8, -1.8], [4.1, 0.9], [4.6, 2.7], [6.0, 5.4], [5.5, 8.2], [7.3, 10.9], [12.4, 16.3],
                 [16.6, 16.3], [20.3, 17.4], [23.4, 16.7], [26.4, 15.7], [3.3, -3.6], [3.6, 0.4], [6.3, 6.4], [5.8, 9.1],
                 [7.2, 10.2], [10.8, 14.0], [12.0, 15.4], [16.1, 14.5], [20.0, 14.9]]


@pytest.mark.parametrize("per_camera", [(1.0, 0.5, 2.5), (1.0, 0.6, 2.0), (1.0, 0.4, 3.0)])
def test_arp_balances_cameras_that_fill_a_corner_of_their_regions(per_camera: tuple[float, float, float]) -> None:
    """System 1's three edges over the courtyard: the fast edge's Voronoi region is large and holds
    three cameras in a corner. A step from its mean camera density grew it over the whole scene and
    left the other two regions without a border to take any back (found by ``radiant run`` on
    strecha-herzjesu-P25: imbalance 49 % after 101 moves, two devices idle); the step by the
    cameras that must cross balances it to the nearest integer split."""
    xy = np.array(_COURTYARD_XY, dtype=np.float64)
    with resources.as_file(resources.files("radiant") / "systems" / "system1.yaml") as p:
        system = load_system(p)
    oracles = [_LinearEdge(f"e{i}", a) for i, a in enumerate(per_camera)]
    res = run_arp(xy, system.edge_positions(xy), oracles)
    counts = np.bincount(res.labels, minlength=3)
    assert (counts > 0).all() and not any(r.is_empty for r in res.regions)
    assert min(res.imbalance) <= 0.15 < res.imbalance[0]
    assert res.times.max() <= 0.6 * res.start_times.max()
    assert_tiling(res.regions, res.bounds)


def test_a_region_with_no_neighbour_left_gives_way_to_the_nearest_emptied_region() -> None:
    """Region 1 grown over the whole survey leaves regions 0 and 2 empty, polygons and all, so a
    shrink has no border to give; the emptied region whose edge is nearest restarts from a disc
    around its edge and takes its cameras from region 1."""
    from radiant.plan.arp import _regrow_empty

    gx, gy = np.meshgrid((np.arange(60) + 0.5) / 20.0, (np.arange(20) + 0.5) / 20.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    t = Tiling([box(0, 0, 1, 1), box(1, 0, 2, 1), box(2, 0, 3, 1)], xy, (0.0, 0.0, 3.0, 1.0), 1e-9)
    t.grow(1, 5.0, (1.5, 0.5))
    assert t.counts.tolist() == [0, 1200, 0] and t.regions[0].is_empty and t.regions[2].is_empty
    assert t.shrink(1, 0.3) == []
    edges = np.array([[0.5, 0.5], [1.5, 0.5], [2.8, 0.5]])
    changed = _regrow_empty(t, 1, 0.3, edges)
    assert sorted(changed) == [0, 1]
    assert t.counts[0] > 0 and t.counts[2] == 0 and t.counts.sum() == 1200
    assert_tiling(t.regions, (0.0, 0.0, 3.0, 1.0))


def test_system2_balances_a_single_flight_line() -> None:
    """60 cameras on one line leave the regions' polygons almost empty; System 2's plan stopped at
    14.2 % after 102 moves with the density step, and converges with the cameras that cross."""
    xy = np.column_stack([np.arange(60) * 2.0, np.zeros(60)])
    with resources.as_file(resources.files("radiant") / "systems" / "system2.yaml") as p:
        system = load_system(p)
    plan = make_plan(xy, system, "radiant")
    assert plan.converged and plan.final_imbalance <= 0.05



#: System 2 over strecha-herzjesu-P25's 25 camera positions: the edges' positions and their completion
#: times for 0..25 cameras under the calibrated profile of a `radiant run` there (full size, counts 1-3).
_COURTYARD25_XY = [[1.929, -5.323], [4.392, -3.8], [5.815, -1.753], [4.061, 0.948], [4.628, 2.744], [6.002, 5.406], [5.513, 8.215], [7.302, 10.911], [9.723, 13.591], [12.384, 16.33], [16.577, 16.335], [20.349, 17.433], [23.424, 16.655], [26.376, 15.65], [3.287, -3.551], [3.575, 0.365], [4.565, 3.446], [6.28, 6.428], [5.848, 9.095], [7.218, 10.229], [10.813, 14.041], [12.002, 15.389], [16.102, 14.456], [20.028, 14.902], [23.506, 15.774]]
_COURTYARD25_EDGES = [[6.819, 0.366], [19.531, -1.227], [9.263, 12.427], [21.486, 10.606]]
_COURTYARD25_TIMES = [
    [0.0, 3.48, 4.131, 6.196, 4.48, 6.546, 6.721, 8.786, 8.961, 11.026, 11.201, 13.267, 13.441, 15.507, 15.682, 17.747, 17.922, 19.987, 20.162, 22.228, 22.402, 24.468, 24.643, 26.708, 26.883, 28.948],
    [0.0, 3.486, 4.143, 6.215, 4.493, 6.564, 6.739, 8.033, 8.207, 9.161, 9.336, 11.407, 11.582, 12.486, 13.828, 14.003, 16.075, 16.25, 16.765, 18.496, 18.671, 20.694, 20.918, 21.092, 23.164, 23.339],
    [0.0, 8.016, 9.297, 13.946, 11.154, 14.296, 16.731, 19.12, 22.308, 23.943, 27.885, 28.767, 33.415, 33.637, 38.239, 39.214, 43.063, 44.791, 47.886, 50.368, 52.71, 55.945, 57.533, 61.522, 62.357, 67.006],
    [0.0, 6.154, 7.165, 10.747, 9.647, 11.097, 14.471, 14.854, 18.436, 19.469, 22.194, 24.293, 25.951, 29.117, 29.708, 33.29, 34.115, 37.048, 38.939, 40.805, 43.762, 44.562, 48.145, 48.761, 51.902, 53.584]]


class _TableEdge:
    """An edge answering from a table of completion times by camera count."""

    def __init__(self, times: list[float]) -> None:
        self.times = times

    def capacity(self) -> float:
        return float(len(self.times) - 1)

    def completion_time(self, n_cameras: int) -> float:
        return self.times[n_cameras]


def test_a_long_density_step_is_checked_against_the_cameras_that_cross() -> None:
    """A density step trusted once is not trusted when it is long: region 2's density came from the
    whole survey while it was empty, agreed then, and later grew it 7.3 m over every camera of the
    other three regions (the plan ended at 32 % imbalance, the slowest edge at 0.65 of the start's
    time; the density step alone: 64 %, 0.75)."""
    oracles = [_TableEdge(t) for t in _COURTYARD25_TIMES]
    res = run_arp(np.array(_COURTYARD25_XY), np.array(_COURTYARD25_EDGES), oracles)
    assert (np.bincount(res.labels, minlength=4) > 0).all()
    assert min(res.imbalance) <= 0.15
    assert res.times.max() <= 0.55 * res.start_times.max()


@pytest.mark.parametrize("planner", ["radiant", "even"])
def test_capacity_is_asked_once_and_its_error_names_the_system_file(planner: str) -> None:
    """At run time each capacity question is a message to an edge: one per edge and plan."""
    from radiant.plan.planner import plan_regions

    doc = system_doc([{"name": "e0", "position_frac": [0.5, 0.5], "uplink": 1e7,
                       "devices": [{"name": "d0", "class": "tiny", "uplink": 1e6}]}],
                     {"tiny": {"train_s": [1.0], "init_s": [1.0], "model_bytes": [1.0], "max_images": 10}})
    system = parse_system(doc, "tiny.yaml")
    asked: list[int] = []

    class Counting(LocalEdge):
        def capacity(self) -> float:
            asked.append(1)
            return super().capacity()

    with pytest.raises(InfeasibleSystemError, match=r"^tiny.yaml: the system cannot hold the scene"):
        plan_regions(lawnmower(), system, [Counting(e) for e in system.edges], planner)
    assert len(asked) == 1
    asked.clear()
    xy = lawnmower()[:8]  # within the 10 cameras the device takes
    plan_regions(xy, system, [Counting(e) for e in system.edges], planner, max_iterations=5)
    assert len(asked) == len(system.edges)


# A case where the balanced plan ARP reached was slower than the Voronoi start, which it then
# returned: found by a random search (seed 7, trial 1262), kept as it was
_REVERTED_XY = [
    [5.387837746197, 8.540683049309], [-3.913003834391, 8.389322813541],
    [3.353509153316, 9.814355285106], [-3.317634883313, -2.891032477284],
    [7.933222348203, 7.107214401017], [1.817908850044, -2.515522195049],
    [-9.700977475744, -8.916019151045], [-0.209545246442, -5.914881981129],
    [-2.75555153132, 0.488287867939], [-5.905949958811, -0.489230543012],
    [-2.506047839719, 8.471599267877], [8.05202750227, 6.172859703812],
    [1.11149666346, -8.665685046171], [-0.640840768945, -4.915654160328],
    [8.01953019898, -3.854431639366], [2.626110119404, 8.039313170326],
    [-9.547032567028, -0.056472199611], [0.31532020766, -8.456761909705],
    [-1.736432669365, -9.384986399851], [3.365486414595, 6.210131835334],
    [-0.403893809792, -5.089597720691], [-4.236675796636, -8.138122287813],
    [7.475337430681, -2.720428084484], [0.814056951022, 1.384198502992],
]
_REVERTED_EDGES = [{"name": "e0", "position_frac": [0.08885474640001689, 0.8849213701919039], "uplink": 10000000.0, "aggregate_s": [1.0007237389125345, 0.9889477181285597], "devices": [{"name": "e0d0", "class": "c1", "uplink": 10000000.0}]}, {"name": "e1", "position_frac": [0.9622402708805919, 0.6244289943763603], "uplink": 10000000.0, "aggregate_s": [10.830100118669444, 0.4848367244719103], "devices": [{"name": "e1d0", "class": "c2", "uplink": 10000000.0}, {"name": "e1d1", "class": "c2", "uplink": 10000000.0}]}]
_REVERTED_CLASSES = {"c0": {"train_s": [88.71427573905315, 0.6371829875007324], "init_s": [0.0], "model_bytes": [100000.0, 100000.0]}, "c1": {"train_s": [48.939260266836456, 4.600502770100891], "init_s": [0.0], "model_bytes": [100000.0, 100000.0]}, "c2": {"train_s": [95.46615031041654, 0.34185255509993084], "init_s": [0.0], "model_bytes": [100000.0, 100000.0]}}


def test_converged_says_whether_the_plan_returned_meets_the_threshold() -> None:
    """ARP returns the Voronoi start where its best balanced plan is slower; `converged` is then the
    start's (it said True, from the last iteration, for a plan 13.8 % off a 5 % threshold)."""
    from radiant.plan.planner import make_plan

    plan = make_plan(np.array(_REVERTED_XY), parse_system(system_doc(_REVERTED_EDGES, _REVERTED_CLASSES)))
    assert plan.final_imbalance > 0.05 and not plan.converged
