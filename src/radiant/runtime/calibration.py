"""Calibrated planning (issue 12): the cost profile of *this* run, measured on this host.

Before planning, :func:`resolve_profile` gives the plan the cost functions of the run it is about
to make: the device init (SfM), training and model size and the aggregation time, for the run's
own configuration (image size, step rule, schedule, threads, backend, fusion). It measures them
on a few image counts drawn from the scene (:mod:`radiant.runtime.cost_measurement`), fits them
as ``radiant profile`` does into a profiles document (:mod:`radiant.runtime.profile_document`),
prices the run from it (:mod:`radiant.runtime.profile_pricing`) and derives every device class of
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

import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from radiant._atomic import write_json_atomic
from radiant.plan.system import System
from radiant.runtime.cost_measurement import CalibrationJob, Log, measure_costs
from radiant.runtime.profile_document import host_entry, measured_at, profile_document
from radiant.runtime.profile_pricing import apply_profile
from radiant.runtime.store import fingerprint

ProfileSource = Literal["calibrated", "cached", "file", "assumed"]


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


def _choice(source: ProfileSource, path: Path, doc: Mapping[str, Any], seconds: float) -> ProfileChoice:
    when = measured_at(doc, path)
    age = None
    if when is not None and source == "cached":
        age = max(0.0, (datetime.now(UTC) - when).total_seconds() / 3600.0)
    entry = host_entry(doc)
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
