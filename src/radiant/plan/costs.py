"""Cost model of the paper (Eqns. 5-8 and 13-16) and its non-negative fits.

A cost function is a polynomial ``p(k) = c0 + c1 k + c2 k^2 + ...`` in the number of
images ``k`` with non-negative coefficients, hence non-decreasing for ``k >= 0``; that
monotonicity is what makes RTP exact (see :mod:`radiant.plan.rtp`).

* device time  ``T^n(k) = G(k) + F_n(k) + H(k) / B^n``                (Eqns. 13-16)
  with ``T^n(0) = 0``: a device given no camera does no work.
* edge time    ``T^m = max_n T^n(k_n) + F_m(sum_n k_n) + sum_n H(k_n) / B^m``  (Eqns. 5-8)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Bytes of one Gaussian in the 3DGS PLY layout (62 float32 properties); used to turn a
#: ``max_gaussians`` memory cap into an image cap through the model-size function H.
BYTES_PER_GAUSSIAN = 62 * 4


@dataclass(frozen=True)
class Polynomial:
    """``p(k) = sum_i coeffs[i] * k**i`` with non-negative, finite coefficients.

    ``linear_from``: where given, beyond it ``p`` continues as a line of slope ``slope`` from its value
    there, ``p(k) = p(x0) + slope (k - x0)`` for ``k > x0`` (``slope`` None: the tangent ``p'(x0)``;
    still non-decreasing, ``slope >= 0``); for a cost fitted on small counts whose growth is known to
    become linear past them (:meth:`linear_beyond`, :meth:`proportional_beyond`) or to stop there.

    ``least``: for ``k > 0`` the value is at least this, ``max(p(k), least)`` (still
    non-decreasing); for a job whose smallest sizes cost more than the fit says (a device too
    small to triangulate trains from random points).

    ``below``: ``(k1, most)``: for ``0 < k < k1`` the value is at most ``most``, ``min(p(k), most)``
    (still non-decreasing over ``k > 0``, the counts a job has: it only lowers values below ``k1``;
    a device of no camera costs nothing anyway, Eqns. 13-16); for a job whose smallest sizes skip a
    step the fit prices (one image is not triangulated: its device starts from random points at once,
    where the SfM fit says what two images' SfM costs, :meth:`at_most_below`).

    ``growth``: ``(q, k1)`` adds ``q k (k - k1)`` for ``k > k1`` (``q >= 0``, so still
    non-decreasing) on top of everything above: a fusion whose every step also pays for each
    Gaussian of its model once the model is larger than the one the fit was measured on
    (:meth:`with_growth`).
    """

    coeffs: tuple[float, ...]
    linear_from: float | None = None
    least: float = 0.0
    slope: float | None = None
    growth: tuple[float, float] | None = None
    below: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        assert len(self.coeffs) >= 1, "a polynomial needs at least one coefficient"
        assert all(math.isfinite(c) and c >= 0.0 for c in self.coeffs), self.coeffs
        assert self.linear_from is None or (math.isfinite(self.linear_from) and self.linear_from >= 0.0)
        assert math.isfinite(self.least) and self.least >= 0.0, self.least
        assert self.slope is None or (math.isfinite(self.slope) and self.slope >= 0.0), self.slope
        assert self.growth is None or all(math.isfinite(v) and v >= 0.0 for v in self.growth), self.growth
        assert self.below is None or all(math.isfinite(v) and v >= 0.0 for v in self.below), self.below

    @classmethod
    def of(cls, coeffs: Sequence[float]) -> Polynomial:
        return cls(tuple(float(c) for c in coeffs))

    def _horner(self, x: FloatArray) -> FloatArray:
        acc = np.zeros_like(x)
        for c in reversed(self.coeffs):
            acc = acc * x + c
        return acc

    def _horner_at(self, x: float) -> float:
        """:meth:`_horner` for one value, in Python floats (the same operations in the same order)."""
        acc = 0.0
        for c in reversed(self.coeffs):
            acc = acc * x + c
        return acc

    def derivative_at(self, k: float) -> float:
        """``p'(k)`` of the polynomial itself."""
        return float(sum(i * c * k ** (i - 1) for i, c in enumerate(self.coeffs) if i))

    def _slope_beyond(self, x0: float) -> float:
        return self.derivative_at(x0) if self.slope is None else self.slope

    def __call__(self, k: float | npt.ArrayLike) -> FloatArray:
        """Horner evaluation; with non-negative coefficients every step is monotone in k."""
        x = np.asarray(k, dtype=np.float64)
        acc = self._horner(x)
        x0 = self.linear_from
        if x0 is not None:
            beyond = x > x0
            if np.any(beyond):
                p0 = float(self._horner(np.asarray(x0, dtype=np.float64)))
                acc = np.where(beyond, p0 + self._slope_beyond(x0) * (x - x0), acc)
        if self.below is not None:
            k1, most = self.below
            acc = np.where((x > 0) & (x < k1), np.minimum(acc, most), acc)
        if self.least > 0.0:
            acc = np.where(x > 0, np.maximum(acc, self.least), acc)
        if self.growth is not None:
            q, k1 = self.growth
            acc = acc + q * x * np.maximum(x - k1, 0.0)
        return acc

    def at(self, k: float) -> float:
        """``float(self(k))`` for one count, in Python floats (the same operations in the same order,
        so the same value; the planner asks for ~10^4 of them and numpy's per-call cost dominated)."""
        x = float(k)
        x0 = self.linear_from
        if x0 is not None and x > x0:
            acc = self._horner_at(x0) + self._slope_beyond(x0) * (x - x0)
        else:
            acc = self._horner_at(x)
        if self.below is not None and 0 < x < self.below[0]:
            acc = min(acc, self.below[1])
        if self.least > 0.0 and x > 0:
            acc = max(acc, self.least)
        if self.growth is not None and x > self.growth[1]:
            acc += self.growth[0] * x * (x - self.growth[1])
        return acc

    def scaled(self, factor: float) -> Polynomial:
        """``factor * p`` (factor > 0)."""
        assert factor > 0.0 and math.isfinite(factor), factor
        return Polynomial(tuple(c * factor for c in self.coeffs), self.linear_from, self.least * factor,
                          None if self.slope is None else self.slope * factor,
                          None if self.growth is None else (self.growth[0] * factor, self.growth[1]),
                          None if self.below is None else (self.below[0], self.below[1] * factor))

    def linear_beyond(self, x0: float, slope_scale: float = 1.0) -> Polynomial:
        """This polynomial, continued past ``x0`` along its tangent there with the slope times
        ``slope_scale`` (0: constant past ``x0``)."""
        assert math.isfinite(slope_scale) and slope_scale >= 0.0, slope_scale
        return self.line_beyond(x0, float(slope_scale) * self.derivative_at(float(x0)))

    def proportional_beyond(self, x0: float) -> Polynomial:
        """This polynomial, continued past ``x0 > 0`` along the line through the origin and ``(x0, p(x0))``:
        ``p(k) = p(x0) k / x0``, the cost per unit at ``x0`` kept for every further unit."""
        assert math.isfinite(x0) and x0 > 0.0, x0
        return self.line_beyond(x0, self._horner_at(float(x0)) / float(x0))

    def line_beyond(self, x0: float, slope: float) -> Polynomial:
        """This polynomial, continued past ``x0`` as the line of slope ``slope >= 0`` from its value there."""
        assert math.isfinite(slope) and slope >= 0.0, slope
        return replace(self, linear_from=float(x0), slope=float(slope))

    def at_least(self, value: float) -> Polynomial:
        """This polynomial, at least ``value`` for every ``k > 0``."""
        return replace(self, least=float(value))

    def at_most_below(self, k1: float, value: float) -> Polynomial:
        """This polynomial, at most ``value`` for every ``0 < k < k1`` (see the class docstring)."""
        return replace(self, below=(float(k1), float(value)))

    def with_growth(self, q: float, k1: float) -> Polynomial:
        """This polynomial plus ``q k (k - k1)`` for ``k > k1`` (see the class docstring)."""
        return replace(self, growth=(float(q), float(k1)))

    def as_list(self) -> list[float]:
        return list(self.coeffs)


ZERO = Polynomial((0.0,))


@dataclass(frozen=True)
class FitResult:
    """A non-negative least-squares polynomial fit and its error on the fitted points."""

    poly: Polynomial
    rmse: float  # sqrt(mean((p(k) - y)^2)), in the unit of y
    relative: float  # rmse / mean(|y|); 0 when y is all zero

    def error_dict(self) -> dict[str, float]:
        return {"rmse": self.rmse, "relative": self.relative}


def fit_polynomial(k: npt.ArrayLike, y: npt.ArrayLike, degree: int) -> FitResult:
    """Fit ``y ~ sum_i c_i k^i`` (i <= degree) with ``c_i >= 0`` by NNLS.

    Equivalent to ``argmin_{c >= 0} ||V c - y||_2`` with ``V`` the Vandermonde matrix;
    the columns are scaled to unit norm before solving (and the solution unscaled) so that
    ``k^2`` for k in the thousands does not ruin the conditioning.
    """
    kk = np.asarray(k, dtype=np.float64).ravel()
    yy = np.asarray(y, dtype=np.float64).ravel()
    if kk.shape != yy.shape or kk.size == 0:
        raise ValueError(f"fit needs equally many k and y values (got {kk.size} and {yy.size})")
    if not (np.all(np.isfinite(kk)) and np.all(np.isfinite(yy))):
        raise ValueError("fit points must be finite")
    if np.any(kk < 0):
        raise ValueError("image counts k must be non-negative")
    if degree < 0:
        raise ValueError(f"degree must be >= 0 (got {degree})")
    vander = np.stack([kk**i for i in range(degree + 1)], axis=1)  # (P, degree+1)
    norms = np.linalg.norm(vander, axis=0)
    norms[norms == 0.0] = 1.0
    # Imported here: scipy.optimize would add ~0.2 s to every `radiant plan`, which fits nothing.
    from scipy.optimize import nnls

    scaled_coeffs, _ = nnls(vander / norms, yy)
    coeffs = np.maximum(scaled_coeffs / norms, 0.0)
    poly = Polynomial.of(coeffs.tolist())
    resid = poly(kk) - yy
    rmse = float(np.sqrt(np.mean(resid**2)))
    scale = float(np.mean(np.abs(yy)))
    return FitResult(poly, rmse, rmse / scale if scale > 0 else 0.0)


@dataclass(frozen=True)
class DeviceClass:
    """A kind of device hardware: its fitted cost functions and memory caps."""

    name: str
    train_s: Polynomial  # F_n(k), seconds
    init_s: Polynomial  # G(k), seconds
    model_bytes: Polynomial  # H(k), bytes
    max_images: int | None = None  # Eqn. 20; None = no image cap
    max_gaussians: float | None = None  # optional memory cap in Gaussians
    speed: float = 1.0  # relative to the measured host (informational once scaled)
    aggregate_s: Polynomial | None = None  # edge aggregation F_m on this hardware, if profiled

    def image_cap(self) -> int | None:
        """The Eqn. 20 cap: max_images, tightened by max_gaussians through H(k)."""
        cap = self.max_images
        if self.max_gaussians is not None:
            limit = self.max_gaussians * BYTES_PER_GAUSSIAN
            if self.model_bytes.at(0) > limit:
                return 0
            # largest k with H(k) <= limit; H is non-decreasing so doubling + bisection works
            hi = 1
            while self.model_bytes.at(hi) <= limit and hi < 1 << 40:
                hi *= 2
            lo = hi // 2 if self.model_bytes.at(hi) > limit else hi
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if self.model_bytes.at(mid) <= limit:
                    lo = mid
                else:
                    hi = mid
            cap = lo if cap is None else min(cap, lo)
        return cap

    def derive(self, name: str, speed: float, max_images: int | None = None,
               max_gaussians: float | None = None) -> DeviceClass:
        """This class on hardware ``speed`` times as fast: times / speed, bytes unchanged."""
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"class {name!r}: speed must be a positive number (got {speed})")
        return DeviceClass(
            name=name,
            train_s=self.train_s.scaled(1.0 / speed),
            init_s=self.init_s.scaled(1.0 / speed),
            model_bytes=self.model_bytes,
            max_images=self.max_images if max_images is None else max_images,
            max_gaussians=self.max_gaussians if max_gaussians is None else max_gaussians,
            speed=self.speed * speed,
            aggregate_s=None if self.aggregate_s is None else self.aggregate_s.scaled(1.0 / speed),
        )


@dataclass(frozen=True)
class DeviceTimes:
    """Predicted times of one device for its camera count (Eqns. 13-16), seconds."""

    init: float
    train: float
    com: float

    @property
    def total(self) -> float:
        return self.init + self.train + self.com


def device_times(cls: DeviceClass, uplink: float, k: int) -> DeviceTimes:
    """``G(k), F_n(k), H(k)/B^n``; all zero for k = 0 (an idle device)."""
    if k <= 0:
        return DeviceTimes(0.0, 0.0, 0.0)
    return DeviceTimes(cls.init_s.at(k), cls.train_s.at(k), cls.model_bytes.at(k) / uplink)


def device_time_table(cls: DeviceClass, uplink: float, kmax: int) -> FloatArray:
    """``T^n(j)`` for ``j = 1..kmax`` as an array of shape (kmax,), non-decreasing."""
    j = np.arange(1, kmax + 1, dtype=np.float64)
    t = cls.init_s(j) + cls.train_s(j) + cls.model_bytes(j) / uplink
    # Horner with non-negative terms is monotone already; the accumulate guards rounding.
    return np.maximum.accumulate(t) if t.size else t


@dataclass(frozen=True)
class EdgeTimes:
    """Predicted times of one edge (Eqns. 5-8), seconds."""

    train: float  # max_n T^n (Eqn. 8)
    aggregate: float  # F_m(|C^m|) (Eqn. 7)
    com: float  # sum_n H(k_n) / B^m (Eqn. 6)

    @property
    def total(self) -> float:
        return self.train + self.aggregate + self.com


INFEASIBLE_EDGE = EdgeTimes(math.inf, math.inf, math.inf)
