import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from radiant.plan.costs import BYTES_PER_GAUSSIAN, DeviceClass, Polynomial, device_time_table, fit_polynomial


@given(st.lists(st.floats(0, 1e3), min_size=1, max_size=4))
def test_polynomial_is_monotone_for_nonnegative_coefficients(coeffs: list[float]) -> None:
    p = Polynomial.of(coeffs)
    v = p(np.arange(0, 200))
    assert np.all(np.diff(v) >= 0)
    assert p.at(3) == pytest.approx(sum(c * 3**i for i, c in enumerate(coeffs)))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=4), st.floats(0.0, 100.0))
def test_linear_beyond_is_the_tangent_past_x0_and_stays_monotone(coeffs: list[float], x0: float) -> None:
    p = Polynomial.of(coeffs)
    q = p.linear_beyond(x0)
    k = np.linspace(0.0, 3 * x0 + 10, 301)
    inside = k <= x0
    assert np.array_equal(q(k[inside]), p(k[inside]))  # unchanged up to x0
    slope = sum(i * c * x0 ** (i - 1) for i, c in enumerate(coeffs) if i)
    assert np.allclose(q(k[~inside]), p.at(x0) + slope * (k[~inside] - x0), rtol=1e-9, atol=1e-9)
    assert np.all(np.diff(q(k)) >= -1e-9 * max(1.0, float(q(k).max())))
    assert q.scaled(2.0).at(2 * x0 + 5) == pytest.approx(2.0 * q.at(2 * x0 + 5))  # scaling keeps x0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=4), st.floats(0.0, 100.0), st.floats(0.0, 1.0))
def test_a_scaled_slope_past_x0_stays_monotone_and_zero_is_constant(coeffs: list[float], x0: float,
                                                                    scale: float) -> None:
    p = Polynomial.of(coeffs)
    q = p.linear_beyond(x0, scale)
    k = np.linspace(0.0, 3 * x0 + 10, 301)
    inside = k <= x0
    assert np.array_equal(q(k[inside]), p(k[inside]))
    assert np.allclose(q(k[~inside]), p.at(x0) + scale * p.derivative_at(x0) * (k[~inside] - x0), rtol=1e-9, atol=1e-9)
    assert np.all(np.diff(q(k)) >= -1e-9 * max(1.0, float(q(k).max())))
    flat = p.linear_beyond(x0, 0.0).at_least(1.0).scaled(3.0)  # floors and scaling keep the flat tail
    assert flat.at(x0 + 50) == pytest.approx(flat.at(x0 + 1)) == pytest.approx(3.0 * max(p.at(x0), 1.0))
    with pytest.raises(AssertionError):
        p.linear_beyond(x0, -1.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=4), st.floats(0.5, 100.0), st.floats(0.0, 5.0))
def test_proportional_beyond_keeps_the_cost_per_unit_at_x0(coeffs: list[float], x0: float, least: float) -> None:
    p = Polynomial.of(coeffs)
    q = p.proportional_beyond(x0)
    k = np.linspace(0.0, 3 * x0 + 10, 301)
    inside = k <= x0
    assert np.array_equal(q(k[inside]), p(k[inside]))  # unchanged up to x0
    assert np.allclose(q(k[~inside]), p.at(x0) * k[~inside] / x0, rtol=1e-9, atol=1e-9)  # through the origin
    assert np.all(np.diff(q(k)) >= -1e-9 * max(1.0, float(q(k).max())))
    assert q.scaled(2.0).at(2 * x0 + 5) == pytest.approx(2.0 * q.at(2 * x0 + 5))  # scaling keeps the line
    floored = q.at_least(least)
    assert [floored.at(v) for v in k] == floored(k).tolist()  # the scalar and array paths agree bit for bit
    with pytest.raises(AssertionError):
        p.proportional_beyond(0.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=4), st.floats(0.5, 50.0), st.floats(0.0, 1.0),
       st.floats(0.0, 200.0), st.floats(0.0, 5.0))
def test_growth_adds_q_k_times_k_past_k1_and_stays_monotone(coeffs: list[float], x0: float, q: float, k1: float,
                                                           least: float) -> None:
    """A fusion whose step also pays per Gaussian, once its model outgrows the measured one."""
    p = Polynomial.of(coeffs).proportional_beyond(x0).at_least(least)
    g = p.with_growth(q, k1)
    k = np.linspace(0.0, 3 * max(x0, k1) + 10, 301)
    assert np.array_equal(g(k[k <= k1]), p(k[k <= k1]))  # nothing added up to k1
    beyond = k > k1
    assert np.allclose(g(k[beyond]), p(k[beyond]) + q * k[beyond] * (k[beyond] - k1), rtol=1e-9, atol=1e-9)
    assert np.all(np.diff(g(k)) >= -1e-9 * max(1.0, float(g(k).max())))
    assert [g.at(v) for v in k] == g(k).tolist()  # the scalar and array paths agree bit for bit
    assert g.scaled(2.0).at(k[-1]) == pytest.approx(2.0 * g.at(k[-1]))
    assert g.at_least(least + 1).growth == g.growth and g.proportional_beyond(x0).growth == g.growth


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=4), st.floats(0.5, 5.0), st.floats(0.0, 20.0),
       st.floats(0.0, 5.0))
def test_a_cap_below_k1_lowers_only_the_values_below_it_and_stays_monotone(
        coeffs: list[float], k1: float, most: float, least: float) -> None:
    """A job whose smallest sizes skip a step the fit prices (one image: no SfM)."""
    p = Polynomial.of(coeffs).at_least(least)
    c = p.at_most_below(k1, most)
    k = np.linspace(0.0, 4 * k1 + 5, 201)
    inside = (k > 0) & (k < k1)
    assert np.array_equal(c(k[~inside]), p(k[~inside]))  # unchanged from k1 on, and at 0
    assert np.all(c(k[inside]) <= np.maximum(np.minimum(p(k[inside]), most), least) + 1e-12)
    jobs = c(k[1:])  # a job has a camera or more (k = 0 costs nothing whatever the polynomial says)
    assert np.all(np.diff(jobs) >= -1e-9 * max(1.0, float(jobs.max())))
    assert [c.at(v) for v in k] == c(k).tolist()  # the scalar and array paths agree bit for bit
    assert c.scaled(2.0).at(k1 / 2) == pytest.approx(2.0 * c.at(k1 / 2))
    assert c.proportional_beyond(k1).below == c.below and c.with_growth(0.1, 1.0).below == c.below


def test_proportional_beyond_a_constant_still_grows_with_the_count() -> None:
    flat = Polynomial.of([2.0])  # a fit with no slope at all: the tangent would stay at 2
    assert flat.linear_beyond(4.0).at(8.0) == 2.0
    assert flat.proportional_beyond(4.0).at(8.0) == pytest.approx(4.0)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(0.0, 1e4), min_size=1, max_size=4), st.one_of(st.none(), st.floats(0.0, 1e3)),
       st.floats(0.0, 1e6), st.lists(st.floats(0.0, 1e5), min_size=1, max_size=8), st.floats(0.0, 2.0))
def test_at_is_the_array_evaluation_bit_for_bit(coeffs: list[float], x0: float | None, least: float,
                                                ks: list[float], scale: float) -> None:
    p = Polynomial.of(coeffs) if x0 is None else Polynomial.of(coeffs).linear_beyond(x0, scale)
    p = p.at_least(least)
    values = p(np.asarray(ks))
    assert [p.at(k) for k in ks] == values.tolist()


def test_at_least_floors_every_positive_count_and_stays_monotone() -> None:
    p = Polynomial.of([0.0, 2.0]).linear_beyond(10.0).at_least(5.0)
    assert p.at(0) == 0.0  # no job, no cost
    assert [p.at(k) for k in (1, 2, 3)] == [5.0, 5.0, 6.0]
    assert np.all(np.diff(p(np.arange(0, 40))) >= 0)
    q = p.scaled(0.5)
    assert q.at(1) == 2.5 and q.at(20) == pytest.approx(0.5 * p.at(20))  # scaling keeps the floor's share
    assert p.linear_beyond(20.0).least == 5.0


def test_linear_beyond_a_quadratic_grows_less_than_the_quadratic() -> None:
    quad = Polynomial.of([0.0, 0.127, 0.00314])  # the default-scale calibration's aggregation fit
    lin = quad.linear_beyond(25.0)
    assert lin.at(175) == pytest.approx(quad.at(25) + (0.127 + 2 * 0.00314 * 25) * 150)
    assert lin.at(175) < 0.5 * quad.at(175)


def test_fit_recovers_exact_polynomial() -> None:
    k = np.array([8, 16, 32, 64, 128], dtype=float)
    y = 3.0 + 0.5 * k + 0.002 * k**2
    fit = fit_polynomial(k, y, 2)
    assert fit.poly.coeffs == pytest.approx((3.0, 0.5, 0.002), rel=1e-6)
    assert fit.rmse < 1e-8 and fit.relative < 1e-10


def test_fit_keeps_coefficients_nonnegative_and_reports_error() -> None:
    k = np.array([1, 2, 3, 4, 5], dtype=float)
    y = 10.0 - k  # decreasing data: the best monotone fit is a constant
    fit = fit_polynomial(k, y, 2)
    assert all(c >= 0 for c in fit.poly.coeffs)
    assert fit.poly.coeffs[1] == 0 and fit.poly.coeffs[2] == 0
    assert fit.poly.coeffs[0] == pytest.approx(np.mean(y))
    assert fit.rmse == pytest.approx(np.sqrt(np.mean((y - y.mean()) ** 2)))
    assert fit.relative == pytest.approx(fit.rmse / np.mean(np.abs(y)))


def test_fit_rejects_bad_points() -> None:
    with pytest.raises(ValueError, match="equally many k and y values"):
        fit_polynomial([1, 2], [1.0], 1)
    with pytest.raises(ValueError, match="equally many k and y values"):
        fit_polynomial([], [], 1)
    with pytest.raises(ValueError, match="fit points must be finite"):
        fit_polynomial([1, 2], [1.0, math.nan], 1)
    with pytest.raises(ValueError, match="must be non-negative"):
        fit_polynomial([-1, 2], [1.0, 2.0], 1)
    with pytest.raises(ValueError, match="degree must be >= 0"):
        fit_polynomial([1, 2], [1.0, 2.0], -1)


def _cls(**kw: object) -> DeviceClass:
    base = dict(name="a", train_s=Polynomial.of([10, 2]), init_s=Polynomial.of([1, 0.5]),
                model_bytes=Polynomial.of([100, 1000]))
    base.update(kw)
    return DeviceClass(**base)  # type: ignore[arg-type]


def test_derive_scales_times_not_bytes() -> None:
    a = _cls(max_images=50, aggregate_s=Polynomial.of([4, 1]))
    b = a.derive("b", 0.25)
    assert b.train_s.coeffs == (40.0, 8.0)
    assert b.init_s.coeffs == (4.0, 2.0)
    assert b.model_bytes == a.model_bytes
    assert b.aggregate_s is not None and b.aggregate_s.coeffs == (16.0, 4.0)
    assert b.max_images == 50 and b.speed == 0.25
    with pytest.raises(ValueError):
        a.derive("c", 0.0)


@settings(max_examples=30)
@given(st.integers(1, 10**6))
def test_max_gaussians_cap_is_the_largest_fitting_k(max_g: int) -> None:
    cls = _cls(model_bytes=Polynomial.of([500.0, 2000.0]), max_gaussians=float(max_g))
    cap = cls.image_cap()
    limit = max_g * BYTES_PER_GAUSSIAN
    assert cap is not None
    assert cls.model_bytes.at(cap) <= limit or cap == 0
    assert cls.model_bytes.at(cap + 1) > limit


def test_device_time_table_matches_definition() -> None:
    cls = _cls()
    t = device_time_table(cls, 100.0, 5)
    j = np.arange(1, 6)
    np.testing.assert_allclose(t, 10 + 2 * j + 1 + 0.5 * j + (100 + 1000 * j) / 100.0)
