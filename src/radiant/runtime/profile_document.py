"""The calibrated profile as a document (issue 12): a profiles.json of one measured host class,
made from a calibration's measured points (:func:`profile_document`) and checked when read back
(:func:`check_calibrated_fields`).

Beside the class's fit (:func:`radiant.plan.fit_profile`) the document holds what the pricing
rules of :mod:`radiant.runtime.profile_pricing` need and a plain fit cannot say: the measured
points, the counts whose SfM fell back, the epochs the fusion was timed at, the cloud's thread
factor and how a fusion's step grows with its model. :mod:`radiant.runtime.calibration` caches the
documents and chooses one for a run.
"""

from __future__ import annotations

import math
import platform
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from radiant.plan import fit_profile

#: Fit degrees of a calibration (aggregation may grow faster than linearly: more views *and* more
#: Gaussians per view).
CALIBRATION_DEGREES = {"train_s": 2, "init_s": 2, "model_bytes": 1, "aggregate_s": 2}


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
    entry = host_entry(doc)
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



def host_entry(doc: Mapping[str, Any]) -> Mapping[str, Any]:
    """The host class of a profiles.json document (its fit, points and fit errors)."""
    return doc.get("classes", {}).get(doc.get("host", "host"), {})

