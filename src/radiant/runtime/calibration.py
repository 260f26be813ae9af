"""Calibrated planning (issue 12): the cost profile of *this* run, measured on this host.

Before planning, :func:`resolve_profile` gives the plan the cost functions of the run it is about
to make: the device init (SfM), training and model size and the aggregation time, for the run's
own configuration (image size, step rule, schedule, threads, backend, fusion). It measures them
on a few image counts drawn from the scene (:mod:`radiant.runtime.cost_measurement`), fits them
as ``radiant profile`` does (:func:`radiant.plan.fit_profile`) and derives every device class of
the system file from the host profile by the class's relative speed
(:mod:`radiant.plan.calibrated`). The measured profile is cached, keyed by configuration and host,
and reused by the next run with the same key.

``RunConfig.profile``: ``calibrate`` (default: cached profile, else measure), ``assumed`` (the
system file's classes as written), or a profiles.json path. The choice, the file and the seconds
spent measuring are reported (``latency.json`` ``profile``, report.md).

The cache: ``$RADIANT_PROFILE_CACHE``, else ``~/.cache/radiant/profiles/``, one
``KEY.json`` per key (a profiles.json document with the key's configuration and host beside the
fit), written atomically.
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np

from radiant._atomic import write_json_atomic
from radiant.aggregate.strategy import FusionMode
from radiant.plan import fit_profile, load_profiles
from radiant.plan.calibrated import system_with_profile
from radiant.plan.costs import ZERO, DeviceClass, Polynomial
from radiant.plan.rtp import MIN_DEVICE_IMAGES
from radiant.plan.system import System
from radiant.runtime.cost_measurement import CalibrationJob, Log, measure_costs
from radiant.runtime.store import fingerprint

ProfileSource = Literal["calibrated", "cached", "file", "assumed"]
#: Fit degrees of a calibration (aggregation may grow faster than linearly: more views *and* more
#: Gaussians per view).
CALIBRATION_DEGREES = {"train_s": 2, "init_s": 2, "model_bytes": 1, "aggregate_s": 2}


@dataclass(frozen=True)
class ProfileChoice:
    """Which cost profile the plan used, and what it cost to get."""

    source: ProfileSource
    path: str | None = None
    host_s: float = 0.0
    """Seconds spent measuring in this run (0 when reused or assumed)."""
    key: str | None = None
    counts: tuple[int, ...] = ()
    """The image counts the profile's fits are made of."""
    fallback_counts: tuple[int, ...] = ()
    """Counts measured too, whose SfM fell back to random points: not fitted (below the fitted ones, a
    floor on the training price: :func:`_fallback_floor`)."""
    fitted_fallback: tuple[int, ...] = ()
    """Counts whose SfM fell back and which were fitted all the same, because fewer than two counts
    triangulated: the profile then prices random-point jobs, and a device whose SfM succeeds (with
    more images than the counts had, or other ones) may depart from it far."""
    gaussians_per_image: float | None = None
    """The measured Gaussians per image of the host profile (for spotting unusual growth)."""
    fit_error: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    measured_at: str | None = None
    """When the profile was measured (UTC, ISO 8601; a cached profile written before 2026-12-25: its
    file's modification time), None for an assumed one."""
    age_h: float | None = None
    """Hours between its measurement and this run's use of it (a cached profile's only)."""

    def as_dict(self) -> dict[str, Any]:
        return {"source": self.source, "path": self.path, "host_s": self.host_s, "key": self.key,
                "counts": list(self.counts), "fallback_counts": list(self.fallback_counts),
                "fitted_fallback": list(self.fitted_fallback),
                "gaussians_per_image": self.gaussians_per_image,
                "fit_error": {k: dict(v) for k, v in self.fit_error.items()},
                "measured_at": self.measured_at, "age_h": self.age_h}


def host_identity() -> dict[str, Any]:
    """What identifies this host's speed for the cache key. Not torch's thread count: it is process
    state that every training changes (the run's threads are in the configuration instead)."""
    import torch

    return {"node": platform.node(), "machine": platform.machine(), "processor": platform.processor(),
            "system": platform.system(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__}


def cache_dir(configured: Path | None) -> Path:
    if configured is not None:
        return Path(configured)
    env = os.environ.get("RADIANT_PROFILE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "radiant" / "profiles"


def profile_document(points: Mapping[str, Sequence[float]], key: str, configuration: Mapping[str, Any],
                     host: Mapping[str, Any], seconds: float) -> dict[str, Any]:
    """A profiles.json document (``radiant.plan.load_profiles`` reads it) of one measured class."""
    keep = np.ones(len(points["k"]), dtype=bool)
    sfm = np.asarray(points.get("sfm", keep), dtype=bool)
    if 2 <= sfm.sum() < sfm.size:
        # a count whose SfM fell back trained a different model (random points): a departure, not the cost
        # of its image count; fitted only where no more than one SfM point would be left
        keep = sfm
    fit_points = {k: [v for v, kept in zip(points[k], keep, strict=True) if kept]
                  for k in ("k", "train_s", "init_s", "model_bytes", "aggregate_s")}
    entry = fit_profile(fit_points, degrees=CALIBRATION_DEGREES)
    entry["points"]["gaussians"] = [float(v) for v, kept in zip(points["gaussians"], keep, strict=True) if kept]
    entry["excluded_fallback"] = {k: [float(v) for v, kept in zip(points[k], keep, strict=True) if not kept]
                                  for k in ("k", "train_s", "init_s", "gaussians")}
    # fell back, and fitted all the same (fewer than two counts triangulated): the report says so
    entry["fitted_fallback"] = [float(k) for k, kept, s in zip(points["k"], keep, sfm, strict=True) if kept and not s]
    epochs = points.get("aggregate_epochs") or [0.0]
    return {"host": "host", "machine": platform.platform(), "key": key, "configuration": dict(configuration),
            "host_identity": dict(host), "measured_at": utc_now(), "calibration_s": seconds,
            "aggregate_epochs": float(epochs[0]),
            "cloud_aggregate_factor": cloud_aggregate_factor(points, configuration.get("cloud_threads")),
            "aggregate_growth": aggregate_growth(points),
            "classes": {"host": entry}}


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def measured_at(doc: Mapping[str, Any], path: Path) -> datetime | None:
    """When the profile ``doc`` (read from ``path``) was measured: its ``measured_at``, else (a file
    written before the field existed, or hand-made) the file's modification time."""
    text = doc.get("measured_at")
    if isinstance(text, str):
        try:
            when = datetime.fromisoformat(text)
            return when if when.tzinfo is not None else when.replace(tzinfo=UTC)
        except ValueError:
            pass
    try:
        return datetime.fromtimestamp(path.stat().st_mtime, UTC)
    except OSError:
        return None


def aggregate_growth(points: Mapping[str, Sequence[float]]) -> dict[str, float] | None:
    """How a fusion's step grows with its model: the largest count's Gaussians and those ownership
    keeps of them per view (:func:`radiant.runtime.fusion_timing.owned_per_view`), and the
    seconds per Gaussian per retraining step (:func:`~radiant.runtime.fusion_timing.step_per_unseen_gaussian`,
    timed by the second largest count); None where not measured."""
    owned, per = points.get("owned_per_view") or [], points.get("aggregate_step_per_gaussian_s") or []
    i = int(np.argmax(points["k"]))
    if len(owned) <= i or float(owned[i]) <= 0 or not per:
        return None
    return {"gaussians": float(points["gaussians"][i]), "owned_per_view": float(owned[i]),
            "step_per_gaussian_s": float(max(per))}  # one count timed it (the second largest)


def cloud_aggregate_factor(points: Mapping[str, Sequence[float]], cloud_threads: int | None = None) -> float:
    """The cloud's aggregation time on its own threads over the edges' on theirs, as the largest
    count measured it (1 where it was not measured: the cloud computes as the edges do), and at least
    ``1 / cloud_threads`` where they are given.

    Under a local Ray instance an edge fuses on one core, beside the devices still training, and
    the cloud on every core once they are done; the fitted aggregation is the edges', so the cloud
    is priced at it times this factor. (Until session 18 the cloud computed on one core too: Ray's
    OMP_NUM_THREADS set its torch to one thread.)"""
    cloud = points.get("aggregate_cloud_s") or []
    ks, edge = points["k"], points["aggregate_s"]
    i = int(np.argmax(ks))
    if len(cloud) <= i or float(cloud[i]) <= 0 or float(edge[i]) <= 0:
        return 1.0
    # at least 1/threads: CPU time per thread on n threads is no less than 1/n of one thread's. A
    # fusion of a few hundredths of a second timed below that (0.14 on two threads, session 25: the
    # edges' timing, first, paid the one-time costs) and priced the cloud at a third of its time
    factor = float(cloud[i]) / float(edge[i])
    return factor if not cloud_threads else max(factor, 1.0 / int(cloud_threads))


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


def check_calibrated_fields(doc: Mapping[str, Any], path: Path) -> None:
    """ValueError naming ``path`` and the key, for the fields a calibration adds to a profiles file
    (what :func:`radiant.plan.load_profiles` checks is the classes' fits): the measured points, the
    fallback counts, the fusion's epochs, cloud factor and growth, the fit errors. A hand-edited or
    damaged file said ``'str' object has no attribute 'get'`` before."""
    def fail(key: str, problem: str) -> NoReturn:
        raise ValueError(f"{path}: {key}: {problem}")

    def number(key: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            fail(key, f"must be a finite number (got {value!r})")
        return float(value)

    def lists_of_numbers(key: str, value: Any) -> None:
        if not isinstance(value, Mapping):
            fail(key, f"must be a mapping of lists of numbers (got {type(value).__name__})")
        for name, items in value.items():
            if not isinstance(items, list):
                fail(f"{key}.{name}", f"must be a list of numbers (got {type(items).__name__})")
            for i, item in enumerate(items):
                number(f"{key}.{name}[{i}]", item)

    when = doc.get("measured_at")
    if when is not None:
        if not isinstance(when, str):
            fail("measured_at", f"must be an ISO 8601 time (got {when!r})")
        try:
            datetime.fromisoformat(when)
        except ValueError:
            fail("measured_at", f"must be an ISO 8601 time (got {when!r})")
    for key in ("aggregate_epochs", "cloud_aggregate_factor"):
        if doc.get(key) is not None and number(key, doc[key]) < 0:
            fail(key, f"must be >= 0 (got {doc[key]!r})")
    growth = doc.get("aggregate_growth")
    if growth is not None:
        if not isinstance(growth, Mapping):
            fail("aggregate_growth", f"must be a mapping (got {type(growth).__name__})")
        for name in ("gaussians", "owned_per_view", "step_per_gaussian_s"):
            if name not in growth:
                fail("aggregate_growth", f"missing {name}")
            number(f"aggregate_growth.{name}", growth[name])
    entry = _host_entry(doc)
    where = f"classes.{doc.get('host', 'host')}"
    for name in ("points", "excluded_fallback"):
        if entry.get(name) is not None:
            lists_of_numbers(f"{where}.{name}", entry[name])
    if entry.get("fitted_fallback") is not None:
        lists_of_numbers(where, {"fitted_fallback": entry["fitted_fallback"]})
    fit_error = entry.get("fit_error")
    if fit_error is not None:
        if not isinstance(fit_error, Mapping) or not all(isinstance(v, Mapping) for v in fit_error.values()):
            fail(f"{where}.fit_error", "must be a mapping of mappings")


def apply_profile(system: System, doc_path: Path, job: CalibrationJob) -> tuple[System, DeviceClass, dict[str, Any]]:
    """``system`` on the host class of the profiles file ``doc_path``."""
    profiles = load_profiles(doc_path)
    check_calibrated_fields(profiles.document, doc_path)
    host = profiles.classes[profiles.host]
    measured = float(profiles.document.get("aggregate_epochs", job.aggregation.epochs))
    entry = _host_entry(profiles.document)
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



def _host_entry(doc: Mapping[str, Any]) -> Mapping[str, Any]:
    """The host class of a profiles.json document (its fit, points and fit errors)."""
    return doc.get("classes", {}).get(doc.get("host", "host"), {})


def _choice(source: ProfileSource, path: Path, doc: Mapping[str, Any], seconds: float) -> ProfileChoice:
    when = measured_at(doc, path)
    age = None
    if when is not None and source == "cached":
        age = max(0.0, (datetime.now(UTC) - when).total_seconds() / 3600.0)
    entry = _host_entry(doc)
    pts = entry.get("points", {})
    gpi = None
    if pts.get("gaussians") and pts.get("k"):
        gpi = float(np.sum(pts["gaussians"]) / np.sum(pts["k"]))
    fallback = tuple(int(k) for k in (entry.get("excluded_fallback") or {}).get("k", []))
    fitted_fallback = tuple(int(k) for k in entry.get("fitted_fallback") or [])
    return ProfileChoice(source, str(path), seconds, doc.get("key"), tuple(int(k) for k in pts.get("k", [])),
                         fallback, fitted_fallback, gpi, entry.get("fit_error", {}),
                         None if when is None else when.isoformat(timespec="seconds"), age)


def fitted_fallback_warning(choice: ProfileChoice) -> str | None:
    """One line where the profile was fitted on counts whose SfM fell back (:attr:`ProfileChoice.fitted_fallback`)."""
    if not choice.fitted_fallback:
        return None
    every = len(choice.fitted_fallback) == len(choice.counts)
    return (f"profile: SfM fell back to random points on {'every count' if every else 'the counts'} "
            f"{list(choice.fitted_fallback)} measured, and fewer than two counts triangulated, so the profile "
            "prices random-point jobs: devices whose SfM succeeds may take far from their prices (the scene's "
            "views may overlap too little for a few of them, or `--profile-counts` can name larger counts)")


def resolve_profile(profile: str, system: System, job: CalibrationJob, *, cache: Path | None = None,
                    counts: Sequence[int], lanes: int = 1, log: Log | None = None,
                    recalibrate: bool = False) -> tuple[System, ProfileChoice]:
    """The system the plan uses and which profile it is on (see the module docstring); a
    calibration measures ``counts`` (:func:`radiant.runtime.cost_measurement.default_counts` unless
    the run names them; part of the key through ``job.configuration``, as ``lanes`` is, which is as
    in :func:`measure_costs`). ``recalibrate``: measure even where the cache holds the key, and
    replace the entry (the key names the configuration and the host, not the host's speed that day)."""
    if recalibrate and profile != "calibrate":
        raise ValueError(f"recalibrate needs profile calibrate (got {profile!r})")
    if profile == "assumed":
        if log is not None and (unpriced := system.unpriced_note()) is not None:
            log(f"profile: {unpriced} (the default --profile calibrate measures them)")
        return system, ProfileChoice("assumed", system.source)
    if profile != "calibrate":
        path = Path(profile)
        if not path.exists():  # (a folder is refused by load_profiles, naming it)
            raise FileNotFoundError(f"--profile {path}: profiles file not found")
        sys2, _host, doc = apply_profile(system, path, job)
        return sys2, _choice("file", path, doc, 0.0)
    host = host_identity()
    key = fingerprint({"configuration": dict(job.configuration), "host": host})
    path = cache_dir(cache) / f"{key}.json"
    if path.is_file() and recalibrate:
        if log is not None:
            log(f"profile: measuring again as asked (--recalibrate), replacing {path}")
    elif path.is_file():
        try:
            sys2, _host, doc = apply_profile(system, path, job)
            choice = _choice("cached", path, doc, 0.0)
            if log is not None:
                age = "" if choice.age_h is None else f", measured {age_text(choice.age_h)} ago"
                log(f"profile: reusing the calibrated profile {path}{age} (--recalibrate measures it again, "
                    f"should this host's speed have changed since)")
                if (warning := fitted_fallback_warning(choice)) is not None:
                    log(warning)
            return sys2, choice
        except ValueError as exc:  # a damaged cache entry is measured again, not trusted
            if log is not None:
                log(f"profile: cached {path} unusable ({exc}); measuring again")
    ks = tuple(counts)
    if log is not None:
        log(f"profile: calibrating this host for this run's configuration on {list(ks)} images")
    t0 = time.perf_counter()
    points = measure_costs(job, ks, log, lanes=lanes)
    seconds = time.perf_counter() - t0
    write_json_atomic(path, profile_document(points, key, job.configuration, host, seconds))
    sys2, _host, doc = apply_profile(system, path, job)
    choice = _choice("calibrated", path, doc, seconds)
    if log is not None and (warning := fitted_fallback_warning(choice)) is not None:
        log(warning)
    return sys2, choice


def age_text(hours: float) -> str:
    """``"12 min"``, ``"2.8 h"``, ``"3.1 days"``: a profile's age as the log and the report give it."""
    if hours < 1.0:
        return f"{hours * 60.0:.0f} min"
    if hours < 48.0:
        return f"{hours:.1f} h"
    return f"{hours / 24.0:.1f} days"
