"""Validation helpers shared by the system-file and profiles-file readers."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from radiant.plan.costs import DeviceClass, Polynomial


class PlanFileError(ValueError):
    """An invalid system or profiles file; the message names the file and the offending field."""


def read_text_file(path: Path, what: str, language: str) -> str:
    """The text of the ``what`` file (a system file, a profiles file) at ``path``, written in
    ``language``: :class:`PlanFileError` for a folder or a file that is not text. FileNotFoundError
    propagates: callers say where the path came from."""
    if path.is_dir():
        raise PlanFileError(f"{path}: is a folder, not a {what}")
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise PlanFileError(f"{path}: not a text file (a {what} is {language})") from None


def _err(src: str, where: str, msg: str) -> PlanFileError:
    return PlanFileError(f"{src}: {where}: {msg}")


def _number(src: str, where: str, value: Any, *, positive: bool = False, allow_zero: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        if isinstance(value, str):
            try:
                value = float(value)  # YAML 1.1 reads "12.5e6" as a string
            except ValueError:
                raise _err(src, where, f"must be a number (got {value!r})") from None
        else:
            raise _err(src, where, f"must be a number (got {value!r})")
    v = float(value)
    if not math.isfinite(v):
        raise _err(src, where, f"must be finite (got {value!r})")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise _err(src, where, f"must be {'positive' if not allow_zero else 'non-negative'} (got {value!r})")
    return v


#: The largest cost coefficient a file may give (seconds, or bytes, per image to a power): far past
#: any real job (1e15 s is 30 million years), and small enough that the planner's sums over
#: thousands of images and the speeds' scaling stay finite.
MAX_COEFFICIENT = 1e15
#: The range of a derived class's relative speed (a millionth to a million times the base's).
SPEED_RANGE = (1e-6, 1e6)


def _poly(src: str, where: str, value: Any) -> Polynomial:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) == 0:
        raise _err(src, where, f"must be a non-empty list of coefficients [c0, c1, ...] (got {value!r})")
    coeffs = [_number(src, f"{where}[{i}]", c) for i, c in enumerate(value)]
    for i, c in enumerate(coeffs):
        if c < 0:
            raise _err(src, f"{where}[{i}]", f"coefficients must be non-negative (got {c})")
        if c > MAX_COEFFICIENT:
            raise _err(src, f"{where}[{i}]", f"{c:g} is beyond any real cost (at most {MAX_COEFFICIENT:g})")
    return Polynomial.of(coeffs)


def _speed(src: str, where: str, value: Any) -> float:
    speed = _number(src, where, value, positive=True, allow_zero=False)
    lo, hi = SPEED_RANGE
    if not lo <= speed <= hi:
        raise _err(src, where, f"must be between {lo:g} and {hi:g} (a relative speed; got {value!r})")
    return speed


def _int_cap(src: str, where: str, value: Any) -> int | None:
    if value is None:
        return None
    v = _number(src, where, value, positive=True)
    if v != int(v) or v < 1:
        raise _err(src, where, f"must be a positive integer (got {value!r})")
    return int(v)


def _mapping(src: str, where: str, value: Any) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _err(src, where, f"must be a mapping (got {type(value).__name__})")
    return value


_CLASS_KEYS = {"train_s", "init_s", "model_bytes", "max_images", "max_gaussians", "speed", "aggregate_s"}
_DERIVE_KEYS = {"derive", "speed", "max_images", "max_gaussians"}


def _parse_class(src: str, name: str, spec: Mapping[str, Any]) -> DeviceClass:
    where = f"classes.{name}"
    unknown = set(spec) - _CLASS_KEYS
    if unknown:
        raise _err(src, where, f"unknown keys {sorted(unknown)}")
    for key in ("train_s", "init_s", "model_bytes"):
        if key not in spec:
            raise _err(src, where, f"missing {key}")
    max_g = spec.get("max_gaussians")
    return DeviceClass(
        name=name,
        train_s=_poly(src, f"{where}.train_s", spec["train_s"]),
        init_s=_poly(src, f"{where}.init_s", spec["init_s"]),
        model_bytes=_poly(src, f"{where}.model_bytes", spec["model_bytes"]),
        max_images=_int_cap(src, f"{where}.max_images", spec.get("max_images")),
        max_gaussians=None if max_g is None else _number(src, f"{where}.max_gaussians", max_g, positive=True,
                                                          allow_zero=False),
        speed=_speed(src, f"{where}.speed", spec.get("speed", 1.0)),
        aggregate_s=None if spec.get("aggregate_s") is None else _poly(src, f"{where}.aggregate_s",
                                                                       spec["aggregate_s"]),
    )


