"""Pricing a run from its calibrated profile (issue 12): the rules that turn a measured host
class (:mod:`radiant.runtime.profile_document`) into the system's cost functions, beyond what the
fit says: floors below the measured counts, the training and aggregation prices past the largest
one, and the growth of a fusion with its model (:func:`apply_profile`).

Each rule carries the measurement that chose it; the rounds are in docs/plan.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from radiant.aggregate.strategy import FusionMode
from radiant.plan import load_profiles
from radiant.plan.calibrated import system_with_profile
from radiant.plan.costs import ZERO, DeviceClass, Polynomial
from radiant.plan.rtp import MIN_DEVICE_IMAGES
from radiant.plan.system import System
from radiant.runtime.cost_measurement import CalibrationJob
from radiant.runtime.profile_document import check_calibrated_fields, host_entry


def _fallback_floor(entry: Mapping[str, Any], smallest_fitted: float) -> float:
    """The training time of the costliest count below the fitted ones whose SfM fell back (0 if none).

    Such a count (a single image cannot be triangulated) trains from random points, which cost more
    per step than the SfM points of the counts above it: on brighton-beach-aerial at full size one
    image took 16.0 s against 10.4 s for two and 16.9 s for three (fitted on two and three, the
    line said 3.9 s), and the plan gave the slowest devices one image each, which then trained 2.9x
    their prediction. (RTP now gives a device one image only where its edge holds one camera,
    :data:`radiant.plan.rtp.MIN_DEVICE_IMAGES`, and ARP may still give an edge one; the even
    baseline gives them freely.) A count inside the fitted range that fell back is a failure of
    that patch's SfM, not a size effect, and sets no floor."""
    return max(_excluded_below(entry, "train_s", smallest_fitted), default=0.0)


def _fallback_init(entry: Mapping[str, Any]) -> float | None:
    """The measured initialisation of a job below ``MIN_DEVICE_IMAGES`` images whose SfM fell back
    (the one-image count), or None where none was measured.

    One image is not triangulated: its device starts from random points at once. The SfM fit
    extrapolated to one image priced it at what two images' SfM costs: on strecha-herzjesu-P25 at
    20 steps per image (session 25) the one-image count measured 0.0 s of initialisation, the plan
    said 1.8 s, and ARP balanced an edge of one camera on it (2.3 % predicted imbalance, 72.9 %
    emulated)."""
    below = _excluded_below(entry, "init_s", MIN_DEVICE_IMAGES)
    return max(below) if below else None


def _excluded_below(entry: Mapping[str, Any], field: str, limit: float) -> list[float]:
    """``field`` of the fallen-back counts left out of the fit (``excluded_fallback``) below ``limit`` images."""
    excluded = entry.get("excluded_fallback") or {}
    pairs = zip(excluded.get("k", []), excluded.get(field, []), strict=False)
    return [float(v) for k, v in pairs if float(k) < limit]


def _one_image_floor(train_s: Polynomial, entry: Mapping[str, Any]) -> float:
    """Where no one-image count was measured (the counts of a share of 12 images or more start at
    two): the fitted time of two images (``MIN_DEVICE_IMAGES``), a lower bound.

    A device given one image (an edge of one camera, or the even baseline's split) trains from
    random points, which are no cheaper than two images' SfM points and often dearer: on
    brighton-beach-aerial at full size 25.0-25.8 s for one image against 14.5-15.7 s for two on
    the same class. The fit extrapolated to one image says less than two cost. A measured one-image
    count (:func:`_fallback_floor`) is what prices that job: with it dropped from brighton's counts
    and one image priced as two, ARP gave a slow edge one camera, whose device trained 1.55x
    its price (docs/plan.md, round eight)."""
    excluded = (entry.get("excluded_fallback") or {}).get("k", [])
    measured = [float(k) for k in list(entry.get("points", {}).get("k") or []) + list(excluded)]
    if not measured or min(measured) < MIN_DEVICE_IMAGES:
        return 0.0
    return float(train_s.at(MIN_DEVICE_IMAGES))


def _train(train_s: Polynomial, largest_count: float, floor: float = 0.0, toward_tangent: float | None = 1.0
           ) -> Polynomial:
    """The training time: the fit up to the largest measured count; past it a line whose slope lies
    ``toward_tangent`` of the way from the largest count's cost per image (0: the line through the
    origin) to the fit's tangent (1), :func:`tangent_weight`; constant under a fixed step count
    (``toward_tangent`` None); and at least ``floor`` for any job (:func:`_fallback_floor`).

    Under the fixed step rule the steps do not grow with the images, and a step renders one view
    of a bounded footprint: the demo's 2,000-step devices trained in 28.7 and 33.2 s CPU on 3 and 6
    images and in 30.2-32.2 s on 23-24, where the tangent of the line through the first two said
    59 s (docs/hierarchy.md, "radiant demo", session 9).

    Training costs steps x Gaussians. Steps grow with the images (the per-image rule), and the
    Gaussians per image grow with a small patch and then level off (the default-scale profiles:
    290, 1,364 and 1,180 Gaussians per image at 3, 12 and 26 images), so the quadratic fitted on
    small counts holds curvature that stops: fitted on 3, 6, 12 images it said 62 s at 26 images
    where 26 measured 39 s (the tangent: 44 s), and fast devices given 28-30 images trained in
    0.59-0.64x its prediction (docs/plan.md)."""
    least = max(floor, train_s.least)
    if toward_tangent is None:
        return train_s.linear_beyond(largest_count, 0.0).at_least(least)
    w = min(max(float(toward_tangent), 0.0), 1.0)
    per_image = train_s.at(largest_count) / largest_count if largest_count > 0 else 0.0
    slope = (1.0 - w) * per_image + w * train_s.derivative_at(largest_count)
    return train_s.line_beyond(largest_count, max(slope, 0.0)).at_least(least)


def tangent_weight(entry: Mapping[str, Any]) -> float:
    """How far past the largest count a job's cost per image still grows, from 0 (it stays the
    largest count's: the line through the origin) to 1 (the fit's tangent), as the two largest
    counts say: ``ln(g_L / g_L') / ln(k_L / k_L')`` of their Gaussians per image ``g`` and image
    counts ``k``, within [0, 1].

    A training step costs with the model's Gaussians, so a job's time grows as its steps (the
    images) times its Gaussians per image. Where those have levelled off between the two largest
    counts the step's cost has stopped growing and each further image costs what one of the largest
    count did; where they still grow in proportion to the images the cost grows as the square of
    the images, which the tangent continues. Measured (docs/plan.md, round eleven): System 1's
    counts of 12 and 19 images under the short schedule held 1,163 and 1,236 Gaussians per image
    (weight 0.13), and its 30-image devices trained at 0.67x the tangent and about 1.0x the line
    through the origin; System 2's 10 and 15 held 806 and 1,294 (weight 1), and its 24-26-image
    devices trained at 0.91-1.08x the tangent and 1.3x the line; under the paper schedule, whose
    devices densify to their last step, System 1's counts held 956 and 1,372 (0.79) and its devices
    came in at 0.89-0.95x the tangent (session 17)."""
    pts = entry.get("points", {})
    ks, gs = list(pts.get("k") or []), list(pts.get("gaussians") or [])
    if len(ks) < 2 or len(gs) != len(ks):
        return 1.0
    order = sorted(range(len(ks)), key=lambda i: float(ks[i]))
    (k0, g0), (k1, g1) = [(float(ks[i]), float(gs[i])) for i in order[-2:]]
    if k1 <= k0 or g0 <= 0 or g1 <= 0:
        return 1.0
    return min(max(math.log((g1 / k1) / (g0 / k0)) / math.log(k1 / k0), 0.0), 1.0)


def _aggregate(host: DeviceClass, measured_epochs: float, epochs: int, mode: FusionMode,
               largest_count: float | None) -> Polynomial:
    """The aggregation time for ``epochs`` epochs (it is proportional to them; the merges cost ~nothing).

    Past the largest measured count it grows in proportion to the views, at the cost per view of
    that count (the line through the origin and the fit there): an epoch renders each view once, a
    view sees a bounded footprint, and the largest count (about 3/4 of a device's share) is already a
    footprint's worth of ground, so each further view of an edge's or the cloud's model costs about
    what a view of that part did. The fit's tangent there was steeper: the Gaussians per image still
    grow over the measured nested patches (1,260-1,370 per image at the largest count, against
    about a hundred at the smallest), and that growth stops once a patch is wider than a footprint. On
    the default-scale synthetic runs the tangent priced the edges and the cloud at 1.4-1.8x their
    emulated time (AMD Zen 5, session 14) and the cloud at a median 1.31x (AVX2 EPYC, sessions 10-13);
    the proportional line at 0.83-1.22x on both (docs/plan.md, "Round nine (session 14): the
    aggregation beyond the calibrated counts"). The quadratic itself, extrapolated, had said 2.3x
    and 5.9x."""
    if mode != "aggregate" or epochs <= 0 or host.aggregate_s is None or measured_epochs <= 0:
        return ZERO
    poly = host.aggregate_s.scaled(epochs / measured_epochs)
    return poly if largest_count is None else poly.proportional_beyond(largest_count)


def _with_growth(poly: Polynomial, growth: Mapping[str, float] | None, epochs: int, mode: FusionMode) -> Polynomial:
    """``poly`` plus what a fusion of V views pays for a model larger than the largest count's:
    ``epochs * V * c * (rho V - G)`` once ``rho V > G`` (``G`` the count's Gaussians, ``rho`` those
    ownership keeps per view, ``c`` seconds per Gaussian per step), i.e. ``q V (V - G / rho)``.

    Without it the per-view price of round nine missed the cloud's step growing with the fused model:
    System 2's cloud (46k trainable Gaussians, a 15-image largest count of 20k) took 1.45x its price
    in session 17 (docs/plan.md, round eleven)."""
    if growth is None or mode != "aggregate" or epochs <= 0 or poly is ZERO:
        return poly
    rho, c, g = float(growth["owned_per_view"]), float(growth["step_per_gaussian_s"]), float(growth["gaussians"])
    if rho <= 0 or c <= 0:
        return poly
    return poly.with_growth(epochs * c * rho, g / rho)


def apply_profile(system: System, doc_path: Path, job: CalibrationJob) -> tuple[System, DeviceClass, dict[str, Any]]:
    """``system`` on the host class of the profiles file ``doc_path``."""
    profiles = load_profiles(doc_path)
    check_calibrated_fields(profiles.document, doc_path)
    host = profiles.classes[profiles.host]
    measured = float(profiles.document.get("aggregate_epochs", job.aggregation.epochs))
    entry = host_entry(profiles.document)
    ks = entry.get("points", {}).get("k") or []
    largest = float(max(ks)) if ks else None
    if largest is not None:
        floor = max(_fallback_floor(entry, min(ks)), _one_image_floor(host.train_s, entry))
        fixed = (job.configuration.get("step_rule") or {}).get("kind") == "fixed"
        host = replace(host, train_s=_train(host.train_s, largest, floor, None if fixed else tangent_weight(entry)))
        if (init_one := _fallback_init(entry)) is not None:
            host = replace(host, init_s=host.init_s.at_most_below(MIN_DEVICE_IMAGES, init_one))
    growth = profiles.document.get("aggregate_growth")
    edge = _with_growth(_aggregate(host, measured, job.aggregation.epochs, job.edge_mode, largest),
                        growth, job.aggregation.epochs, job.edge_mode)
    cloud = _with_growth(_aggregate(host, measured, job.cloud_epochs, job.cloud_mode, largest),
                         growth, job.cloud_epochs, job.cloud_mode)
    factor = float(profiles.document.get("cloud_aggregate_factor", 1.0))
    if factor > 0:
        cloud = cloud.scaled(factor)
    return system_with_profile(system, host, edge, cloud), host, dict(profiles.document)


