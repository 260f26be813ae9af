"""A plan.json read back: the one check of its regions for every reader (``radiant extend``
copies them into the new run's plan, ``radiant view`` draws them), so damage is named the same
way wherever it is found."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NoReturn


class PlanFileError(ValueError):
    """plan.json is missing, not JSON, or its regions are not a plan's; the message names the file
    and the field."""


def read_plan_file(path: Path) -> dict[str, Any]:
    """The plan document at ``path`` after :func:`check_plan_regions`."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlanFileError(f"{path}: no such file") from None
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise PlanFileError(f"{path}: not a readable plan ({type(e).__name__}: {e})") from None
    check_plan_regions(path, doc)
    return doc


def check_plan_regions(path: Path, plan: Any) -> None:
    """PlanFileError naming ``path`` and the field, unless every region is what ``radiant plan``
    and ``radiant run`` write: an edge name and camera names, polygons (``parts``, and ``polygon``
    where given) of finite rings of three points or more (none for a region ARP left without
    cameras), a finite position, devices that name themselves and their cameras."""
    def fail(where: str, problem: str) -> NoReturn:
        raise PlanFileError(f"{path}: {where}: {problem}")

    def ring(where: str, value: Any) -> None:
        if not isinstance(value, list) or len(value) < 3:
            fail(where, "must be a ring of three [x, y] points or more")
        for i, xy in enumerate(value):
            if not (isinstance(xy, list) and len(xy) == 2 and all(_finite(v) for v in xy)):
                fail(f"{where}[{i}]", f"must be a finite [x, y] (got {xy!r})")

    regions = plan.get("regions") if isinstance(plan, dict) else None
    if not isinstance(regions, list) or not regions:
        fail("regions", "must be a non-empty list (the run's plan)")
    for i, r in enumerate(regions):
        where = f"regions[{i}]"
        if not isinstance(r, dict):
            fail(where, "must be a mapping")
        if not isinstance(r.get("edge"), str) or not r["edge"]:
            fail(f"{where}.edge", "must be the edge's name")
        where = f"{where} ({r['edge']})"
        cams = r.get("cameras")
        if not isinstance(cams, list) or not all(isinstance(c, str) for c in cams):
            fail(f"{where}.cameras", "must be a list of image names")
        parts = r.get("parts")
        # an edge ARP left idle (its region shrunk away, no camera) is written with no polygon at all
        idle = not cams and parts == [] and r.get("polygon", []) == []
        if not isinstance(parts, list) or not (parts or idle):
            fail(f"{where}.parts", "must be a non-empty list of polygons (empty only for a region without cameras)")
        for j, part in enumerate(parts):
            if not isinstance(part, list) or not part:
                fail(f"{where}.parts[{j}]", "must be a polygon: an outer ring, then any holes")
            for h, rng in enumerate(part):
                ring(f"{where}.parts[{j}][{h}]", rng)
        if "polygon" in r and not idle:
            ring(f"{where}.polygon", r["polygon"])
        if "position" in r and not (isinstance(r["position"], list) and len(r["position"]) == 2
                                    and all(_finite(v) for v in r["position"])):
            fail(f"{where}.position", f"must be a finite [x, y] (got {r['position']!r})")
        devices = r.get("devices")
        if not isinstance(devices, list):
            fail(f"{where}.devices", "must be a list of the region's devices")
        for k, d in enumerate(devices):
            if not (isinstance(d, dict) and isinstance(d.get("device"), str)
                    and isinstance(d.get("cameras"), list) and all(isinstance(c, str) for c in d["cameras"])):
                fail(f"{where}.devices[{k}]", "must name its device and its cameras")


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
