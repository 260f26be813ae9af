"""The profiles file (``profiles.json``) written by ``radiant profile``: fitted cost classes.

Layout::

    {"host": "host",                     # the class measured on this machine
     "machine": "Linux-6.1-x86_64 ...",  # informational
     "classes": {
       "host": {"train_s": [c0, c1, c2], "init_s": [c0, c1, c2], "model_bytes": [c0, c1],
                "aggregate_s": [c0, c1], "max_images": null, "speed": 1.0,
                "points": {"k": [...], "train_s": [...], "init_s": [...], "model_bytes": [...],
                           "aggregate_s": [...]},
                "fit_error": {"train_s": {"rmse": s, "relative": r}, ...}},
       "rtx2080ti": {..., "speed": 0.35, "derived_from": "host"}}}

The measured points are kept beside the fit. A derived class is the measured one on
hardware ``speed`` times as fast: every time divided by ``speed``, bytes unchanged; it
carries no points of its own.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from radiant.plan._validate import SPEED_RANGE, PlanFileError, _err, _mapping, _parse_class, read_text_file
from radiant.plan.costs import DeviceClass, fit_polynomial

#: Polynomial degree of each fitted cost function (train and init may be super-linear,
#: e.g. through densification and pairwise matching; sizes and aggregation are linear).
FIT_DEGREES: dict[str, int] = {"train_s": 2, "init_s": 2, "model_bytes": 1, "aggregate_s": 1}
_REQUIRED_POINTS = ("k", "train_s", "init_s", "model_bytes")
_ENTRY_EXTRA_KEYS = {"points", "fit_error", "derived_from", "excluded_fallback", "fitted_fallback"}


@dataclass(frozen=True)
class Profiles:
    host: str
    classes: Mapping[str, DeviceClass]
    document: Mapping[str, Any] = field(default_factory=dict)  # the raw JSON, for rewriting


def fit_profile(points: Mapping[str, Sequence[float]], max_images: int | None = None,
                max_gaussians: float | None = None, degrees: Mapping[str, int] | None = None) -> dict[str, Any]:
    """Fit every cost function to measured points; return one ``classes`` entry.

    ``points`` holds equally long lists ``k`` (image counts) and ``train_s``, ``init_s``,
    ``model_bytes`` and optionally ``aggregate_s`` (the edge aggregation time for k images),
    as returned by ``radiant.experiments.profiling.measure_points``. ``degrees``: the polynomial
    degree per cost (default :data:`FIT_DEGREES`).
    """
    for key in _REQUIRED_POINTS:
        if key not in points:
            raise ValueError(f"measured points lack {key!r}")
    k = np.asarray(points["k"], dtype=np.float64)
    if k.ndim != 1 or k.size < 1:
        raise ValueError("measured points need at least one image count k")
    entry: dict[str, Any] = {}
    errors: dict[str, dict[str, float]] = {}
    kept: dict[str, list[float]] = {"k": [float(v) for v in k]}
    for key, degree in (FIT_DEGREES if degrees is None else degrees).items():
        if key not in points:
            continue
        y = np.asarray(points[key], dtype=np.float64)
        if y.shape != k.shape:
            raise ValueError(f"measured {key!r} has {y.size} values for {k.size} image counts")
        # with fewer distinct k than coefficients the fit is underdetermined: lower the degree
        deg = min(degree, max(len(np.unique(k)) - 1, 0))
        fit = fit_polynomial(k, y, deg)
        entry[key] = fit.poly.as_list()
        errors[key] = fit.error_dict()
        kept[key] = [float(v) for v in y]
    entry["max_images"] = max_images
    if max_gaussians is not None:
        entry["max_gaussians"] = float(max_gaussians)
    entry["speed"] = 1.0
    entry["points"] = kept
    entry["fit_error"] = errors
    return entry


def derive_entry(base_entry: Mapping[str, Any], base_name: str, speed: float,
                 max_images: int | None = None) -> dict[str, Any]:
    """A ``classes`` entry for hardware ``speed`` times as fast as ``base_name``."""
    if not (speed > 0 and np.isfinite(speed)):
        raise ValueError(f"--speed must be a positive number (got {speed})")
    lo, hi = SPEED_RANGE
    if not lo <= speed <= hi:  # (a class the system files could not derive either)
        raise ValueError(f"--speed must be between {lo:g} and {hi:g}, a relative speed (got {speed:g})")
    out: dict[str, Any] = {}
    for key in ("train_s", "init_s", "aggregate_s"):
        if key in base_entry and base_entry[key] is not None:
            out[key] = [float(c) / speed for c in base_entry[key]]
    out["model_bytes"] = [float(c) for c in base_entry["model_bytes"]]
    out["max_images"] = base_entry.get("max_images") if max_images is None else int(max_images)
    if base_entry.get("max_gaussians") is not None:
        out["max_gaussians"] = base_entry["max_gaussians"]
    out["speed"] = float(base_entry.get("speed", 1.0)) * speed
    out["derived_from"] = base_name
    return out


def parse_profiles(doc: Any, source: str = "<profiles>") -> Profiles:
    root = _mapping(source, "top level", doc)
    classes_raw = _mapping(source, "classes", root.get("classes"))
    if not classes_raw:
        raise _err(source, "classes", "no classes in the profiles file")
    classes: dict[str, DeviceClass] = {}
    for name, entry in classes_raw.items():
        entry = _mapping(source, f"classes.{name}", entry)
        spec = {k: v for k, v in entry.items() if k not in _ENTRY_EXTRA_KEYS}
        classes[str(name)] = _parse_class(source, str(name), spec)
    host = str(root.get("host", next(iter(classes))))
    if host not in classes:
        raise _err(source, "host", f"host class {host!r} is not among the classes {sorted(classes)}")
    return Profiles(host, classes, dict(root))


def read_profiles_document(path: str | Path) -> Any:
    """The JSON document of a profiles file, unchecked (:func:`parse_profiles` checks it);
    :class:`PlanFileError` for a folder, a binary file or invalid JSON. FileNotFoundError
    propagates: callers name the option it came from."""
    p = Path(path)
    text = read_text_file(p, "profiles file", "JSON")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{p}: not valid JSON: {exc}") from None


def load_profiles(path: str | Path) -> Profiles:
    return parse_profiles(read_profiles_document(path), str(Path(path)))


