import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from radiant.plan.costs import DeviceClass, Polynomial, device_times
from radiant.plan.rtp import MIN_DEVICE_IMAGES, RtpSolver, even_allocate, rtp_allocate, sub_regions
from radiant.plan.system import Device

coeff = st.floats(0, 10, allow_nan=False)


@st.composite
def devices(draw: st.DrawFn) -> list[Device]:
    out = []
    for i in range(draw(st.integers(1, 3))):
        cls = DeviceClass(
            name=f"c{i}",
            train_s=Polynomial.of([draw(coeff), draw(coeff), draw(st.floats(0, 0.5))]),
            init_s=Polynomial.of([draw(coeff), draw(coeff)]),
            model_bytes=Polynomial.of([draw(st.floats(0, 1e3)), draw(st.floats(0, 1e3))]),
            max_images=draw(st.one_of(st.none(), st.integers(1, 8))),
        )
        out.append(Device(f"d{i}", cls, draw(st.floats(1.0, 1e3))))
    return out


def brute_force(devs: list[Device], k: int, min_images: int = 1) -> float:
    """The least max time over every allocation whose used devices take at least ``min_images``
    each; where none does, over every allocation (the solver's fallback)."""
    best = math.inf
    for counts in itertools.product(range(k + 1), repeat=len(devs)):
        if sum(counts) != k:
            continue
        if any(d.cls.max_images is not None and c > d.cls.max_images for d, c in zip(devs, counts, strict=True)):
            continue
        if any(0 < c < min_images for c in counts):
            continue
        best = min(best, max(device_times(d.cls, d.uplink, c).total for d, c in zip(devs, counts, strict=True)))
    if math.isinf(best) and min_images > 1:
        return brute_force(devs, k)
    return best


def _meets_minimum_somehow(devs: list[Device], k: int, min_images: int) -> bool:
    caps = [k if d.cls.max_images is None else d.cls.max_images for d in devs]
    return any(sum(c) == k and all(c_n == 0 or c_n >= min_images for c_n in c)
               for c in itertools.product(*(range(cap + 1) for cap in caps)))


@settings(max_examples=300, deadline=None)
@given(devices(), st.integers(0, 10), st.sampled_from([1, MIN_DEVICE_IMAGES, 3]))
def test_rtp_equals_brute_force(devs: list[Device], k: int, min_images: int) -> None:
    alloc = RtpSolver(devs, min_images).allocate(k)
    expected = brute_force(devs, k, min_images)
    if math.isinf(expected):
        assert alloc is None
        return
    assert alloc is not None
    assert int(alloc.counts.sum()) == k
    for d, c in zip(devs, alloc.counts, strict=True):
        assert c >= 0 and (d.cls.max_images is None or c <= d.cls.max_images)
    if _meets_minimum_somehow(devs, k, min_images):  # then no used device takes fewer
        assert all(c == 0 or c >= min_images for c in alloc.counts)
    achieved = max(device_times(d.cls, d.uplink, int(c)).total for d, c in zip(devs, alloc.counts, strict=True))
    assert math.isclose(achieved, expected, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(alloc.time, expected, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(RtpSolver(devs, min_images).optimum(k), expected, rel_tol=1e-12, abs_tol=1e-12)


def test_no_device_is_given_a_single_image_where_another_split_exists() -> None:
    cls = DeviceClass(name="c", train_s=Polynomial.of([1.0, 1.0]), init_s=Polynomial.of([0.0]),
                      model_bytes=Polynomial.of([0.0]))
    devs = [Device("a", cls, 1e9), Device("b", cls, 1e9)]
    assert RtpSolver(devs, 1).allocate(3).counts.tolist() in ([2, 1], [1, 2])  # the paper's RTP
    assert sorted(rtp_allocate(devs, 3).counts.tolist()) == [0, 3]  # radiant's default: two at least
    assert rtp_allocate(devs, 4).counts.tolist() == [2, 2]
    assert sorted(rtp_allocate(devs, 1).counts.tolist()) == [0, 1]  # one camera: one device, whatever the rule


@settings(max_examples=50, deadline=None)
@given(devices(), st.lists(st.integers(0, 40), min_size=1, max_size=6))
def test_solver_reuses_tables_consistently(devs: list[Device], ks: list[int]) -> None:
    solver = RtpSolver(devs)
    for k in ks:  # growing and shrinking k on one cached solver gives the fresh answer
        a, b = solver.allocate(k), rtp_allocate(devs, k)
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert a.time == b.time and np.array_equal(a.counts, b.counts)


@settings(max_examples=80, deadline=None)
@given(devices(), st.integers(0, 30))
def test_even_split_is_equal_within_caps(devs: list[Device], k: int) -> None:
    alloc = even_allocate(devs, k)
    caps = [d.cls.max_images for d in devs]
    if sum(math.inf if c is None else c for c in caps) < k:
        assert alloc is None
        return
    assert alloc is not None and int(alloc.counts.sum()) == k
    uncapped = [c for c, cap in zip(alloc.counts, caps, strict=True) if cap is None or c < cap]
    if uncapped:  # devices below their cap differ by at most one camera
        assert max(uncapped) - min(uncapped) <= 1
    if all(c is None for c in caps):
        assert max(alloc.counts) - min(alloc.counts) <= 1


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 50), st.lists(st.integers(0, 10), min_size=1, max_size=5), st.integers(0, 1000))
def test_sub_regions_are_consecutive_runs_along_the_long_axis(n: int, weights: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1, size=(n, 2)) * np.array([3.0, 1.0])  # x is the longer axis
    # unequal runs, as RTP gives them: the n cameras split in proportion to the weights (some empty)
    w = np.asarray(weights, dtype=np.float64)
    counts = rng.multinomial(n, w / w.sum()) if w.sum() > 0 else np.bincount(np.arange(n) % len(w), minlength=len(w))
    counts = counts.astype(np.int64)
    runs = sub_regions(xy, counts)
    assert [r.size for r in runs] == counts.tolist()
    allidx = np.concatenate(runs) if runs else np.zeros(0)
    assert sorted(allidx.tolist()) == list(range(n))
    if n > 1 and np.ptp(xy[:, 0]) >= np.ptp(xy[:, 1]):
        xs = [xy[r, 0] for r in runs if r.size]
        for a, b in itertools.pairwise(xs):
            assert a.max() <= b.min()
