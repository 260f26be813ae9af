"""Resource-aware Task Partitioning (paper §III-C, Eqns. 13-20) for one edge.

Problem (17)-(20): split ``k`` cameras over devices ``n`` with integer counts ``k_n``,
``sum k_n = k``, ``k_n <= cap_n``, minimising ``max_n T^n(k_n)``.

Exact solution. Each ``T^n`` is non-decreasing in its count, so for a time budget ``T``
device n can take ``a_n(T) = #{j <= cap_n : T^n(j) <= T}`` cameras and
``f(T) = sum_n a_n(T)`` is a non-decreasing step function that jumps only at the values
``T^n(j)``. The optimum ``T* = min {T : f(T) >= k}`` — what bisection on ``T`` converges
to — is therefore exactly the k-th smallest of all the values ``T^n(j)``, read here from the
merged sorted cost tables instead of found by floating-point bisection. Every device then takes
``a_n(T*)`` cameras (the most it can finish by ``T*``), and the surplus from ties at
``T*`` is handed back starting from the last-listed device.

Fewest images per device (radiant's departure from the paper, docs/decisions.md): a device that
gets any camera gets at least ``min_images`` (:data:`MIN_DEVICE_IMAGES`, two: one image cannot be
triangulated, so its device would train from random points, at their cost, a model of one view).
Then device n may take ``0`` or ``m..a_n(T)`` cameras, and ``k`` cameras fit in a budget ``T``
exactly when the ``p = min(k // m, #{n : a_n(T) >= m})`` devices that can take the most hold
``k`` together (every ``p``-device subset holds any count from ``m p`` to its sum); that test is
monotone in ``T``, so ``T*`` is found by bisection over the table values. Where no allocation
meets the minimum (one camera, or too few devices), the unconstrained problem is solved.

Sub-regions (Fig. 7): the edge's cameras sorted along the longer axis of their bounding
rectangle; device n gets the next ``k_n`` of them, in the device order of the system file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from radiant.plan.costs import DeviceTimes, EdgeTimes, device_time_table, device_times
from radiant.plan.system import Device, Edge

IntArray = npt.NDArray[np.int64]


def capacity(devices: Sequence[Device]) -> float:
    """Most cameras the devices can hold together (math.inf without caps)."""
    total = 0.0
    for d in devices:
        cap = d.cls.image_cap()
        total += math.inf if cap is None else cap
    return total


@dataclass(frozen=True)
class Allocation:
    counts: IntArray  # (N,) cameras per device, sums to k
    time: float  # max_n T^n(counts[n]) (Eqn. 17), seconds


#: The fewest cameras RTP gives a device that gets any (see the module docstring).
MIN_DEVICE_IMAGES = 2


class RtpSolver:
    """RTP for one edge's devices, answering any camera count from cached cost tables.

    Keeps, per device, ``T^n(j)`` and ``H(j)`` for ``j = 1..L_n`` (``L_n`` grown by doubling
    up to the device's cap) and their merged sorted values, so that the unconstrained optimum for
    ``k`` cameras is the lookup ``merged[k-1]`` and the allocation ``n_lookups = N`` bisections;
    under ``min_images`` > 1 the optimum is a bisection over the merged values.
    """

    def __init__(self, devices: Sequence[Device], min_images: int = MIN_DEVICE_IMAGES) -> None:
        assert len(devices) >= 1
        if min_images < 1:
            raise ValueError(f"min_images must be at least 1, got {min_images}")
        self.min_images = int(min_images)
        self.devices = list(devices)
        caps = [d.cls.image_cap() for d in self.devices]
        self.caps = [math.inf if c is None else int(c) for c in caps]
        self.capacity = float(sum(self.caps))
        self._len = 0
        self.times: list[npt.NDArray[np.float64]] = []  # per device (L_n,) T^n(1..L_n)
        self.bytes: list[npt.NDArray[np.float64]] = []  # per device (L_n,) H(1..L_n)
        self._merged = np.zeros(0)

    def _ensure(self, k: int) -> None:
        if k <= self._len:
            return
        length = max(k, 2 * self._len, 64)
        self.times, self.bytes = [], []
        for d, cap in zip(self.devices, self.caps, strict=True):
            lim = int(min(cap, length))
            self.times.append(device_time_table(d.cls, d.uplink, lim))
            self.bytes.append(d.cls.model_bytes(np.arange(1, lim + 1, dtype=np.float64)))
        self._merged = np.sort(np.concatenate(self.times))
        self._len = length

    def optimum(self, k: int) -> float:
        """``min max_n T^n(k_n)`` (Eqn. 17) for k cameras; math.inf if the caps cannot hold them."""
        if k <= 0:
            return 0.0
        if k > self.capacity:
            return math.inf
        self._ensure(k)
        t = self._constrained_optimum(k)
        return float(self._merged[k - 1]) if t is None else t

    def _takes(self, budget: float) -> npt.NDArray[np.int64]:
        """``a_n``: the most cameras each device finishes within ``budget``, 0 below the minimum."""
        a = np.array([np.searchsorted(t, budget, side="right") for t in self.times], dtype=np.int64)
        a[a < self.min_images] = 0
        return a

    def _holders(self, a: npt.NDArray[np.int64], k: int) -> npt.NDArray[np.int64]:
        """The devices that take ``k`` cameras under ``a`` (the ``p`` that can take the most, ties to
        the first listed), or an empty array if they cannot hold them."""
        able = np.flatnonzero(a >= self.min_images)
        p = min(k // self.min_images, able.size)
        chosen = able[np.argsort(-a[able], kind="stable")[:p]]
        return chosen if int(a[chosen].sum()) >= k else np.zeros(0, dtype=np.int64)

    def _constrained_optimum(self, k: int) -> float | None:
        """The optimum under ``min_images`` (module docstring), or None where none meets it."""
        if self.min_images <= 1 or k < self.min_images:
            return None
        values = self._merged
        if not self._holders(self._takes(float(values[-1])), k).size:
            return None
        lo, hi = 0, values.size - 1  # values[hi] is feasible; find the first feasible value
        while lo < hi:
            mid = (lo + hi) // 2
            if self._holders(self._takes(float(values[mid])), k).size:
                hi = mid
            else:
                lo = mid + 1
        return float(values[hi])

    def allocate(self, k: int) -> Allocation | None:
        """The optimal integer allocation for k cameras, or None if the caps cannot hold them."""
        n = len(self.devices)
        if k <= 0:
            return Allocation(np.zeros(n, dtype=np.int64), 0.0)
        if k > self.capacity:
            return None
        self._ensure(k)
        t_min = self._constrained_optimum(k)
        if t_min is not None:
            return self._allocate_at_least(k, t_min)
        t_star = float(self._merged[k - 1])  # the unconstrained optimum (k is within the caps)
        counts = np.array([np.searchsorted(t, t_star, side="right") for t in self.times], dtype=np.int64)
        surplus = int(counts.sum()) - k
        # entries strictly below T* number fewer than k, so the surplus is made of ties at T*
        for i in reversed(range(n)):
            if surplus == 0:
                break
            ties = int(counts[i] - np.searchsorted(self.times[i], t_star, side="left"))
            give = min(surplus, ties)
            counts[i] -= give
            surplus -= give
        assert surplus == 0 and int(counts.sum()) == k
        return Allocation(counts, t_star)

    def _allocate_at_least(self, k: int, t_star: float) -> Allocation:
        """The holders at ``t_star`` take what they can; the surplus is handed back one camera at a
        time by the device whose time is largest (ties: the last listed), none below the minimum."""
        a = self._takes(t_star)
        holders = self._holders(a, k)
        counts = np.zeros(len(self.devices), dtype=np.int64)
        counts[holders] = a[holders]
        surplus = int(counts.sum()) - k
        while surplus > 0:
            can = [i for i in holders.tolist() if counts[i] > self.min_images]
            # p <= k // m holders at the minimum each hold at most k, so one above it remains
            i = max(reversed(can), key=lambda j: self.times[j][counts[j] - 1])
            counts[i] -= 1
            surplus -= 1
        assert int(counts.sum()) == k
        return Allocation(counts, t_star)

    def model_bytes(self, counts: IntArray) -> float:
        """``sum_n H(k_n)`` over the devices with cameras (from the cached tables)."""
        return float(sum(self.bytes[i][c - 1] for i, c in enumerate(counts.tolist()) if c > 0))


def rtp_allocate(devices: Sequence[Device], k: int) -> Allocation | None:
    """Optimal integer allocation of ``k`` cameras, or None if the caps cannot hold them."""
    return RtpSolver(devices).allocate(k)


def even_allocate(devices: Sequence[Device], k: int) -> Allocation | None:
    """The paper's "Even": ``k`` split as equally as possible over the devices.

    Equal shares (the first ``k mod N`` devices get one more); where a share exceeds a
    device's memory cap the excess is spread equally over the devices with room left
    (water-filling to a common level), so the split stays feasible whenever the caps allow it.
    """
    n = len(devices)
    caps = [d.cls.image_cap() for d in devices]
    room = np.array([k if c is None else min(c, k) for c in caps], dtype=np.int64)
    if int(room.sum()) < k:
        return None
    # smallest level L with sum_n min(room_n, L) >= k; everyone gets min(room, L - 1) and the
    # remainder goes one each to the first devices with room for L
    lo, hi = 0, k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if int(np.minimum(room, mid).sum()) >= k:
            hi = mid
        else:
            lo = mid
    level = hi if k > 0 else 0
    counts = np.minimum(room, max(level - 1, 0)).astype(np.int64)
    rest = k - int(counts.sum())
    for i in range(n):
        if rest == 0:
            break
        if room[i] >= level:
            counts[i] += 1
            rest -= 1
    assert rest == 0
    times = [device_times(d.cls, d.uplink, int(c)).total for d, c in zip(devices, counts, strict=True)]
    return Allocation(counts, max(times, default=0.0))


def edge_times(edge: Edge, counts: Sequence[int] | IntArray) -> tuple[EdgeTimes, list[DeviceTimes]]:
    """Eqns. 5-8 for an allocation: train = slowest device, aggregate, edge -> cloud upload."""
    devs = [device_times(d.cls, d.uplink, int(c)) for d, c in zip(edge.devices, counts, strict=True)]
    k = int(np.sum(counts))
    if k == 0:
        return EdgeTimes(0.0, 0.0, 0.0), devs
    zbytes = sum(d.cls.model_bytes.at(int(c)) for d, c in zip(edge.devices, counts, strict=True) if c > 0)
    train = max(t.total for t in devs)
    return EdgeTimes(train, edge.aggregate_s.at(k), zbytes / edge.uplink), devs


def sub_regions(xy: npt.NDArray[np.float64], counts: Sequence[int] | IntArray) -> list[IntArray]:
    """Split cameras ``xy`` (K, 2) into consecutive runs along the longer bounding-box axis.

    Returns one index array (into ``xy``) per device with ``counts[n]`` entries; ties in
    the sort key are broken by the other axis and then by index, so the split is
    deterministic.
    """
    k = xy.shape[0]
    assert int(np.sum(counts)) == k, (int(np.sum(counts)), k)
    if k == 0:
        return [np.zeros(0, dtype=np.int64) for _ in counts]
    span = xy.max(axis=0) - xy.min(axis=0)
    major = 0 if span[0] >= span[1] else 1
    order = np.lexsort((np.arange(k), xy[:, 1 - major], xy[:, major])).astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(np.asarray(counts, dtype=np.int64))])
    return [order[bounds[i]:bounds[i + 1]] for i in range(len(counts))]
