"""The finished run an extension grows (``radiant extend``, issue 14): its plan.json and regions,
checked before anything of them is used or copied into the new run's plan."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NoReturn

import shapely
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.regions import polygon_from_ring


class ExtensionError(ValueError):
    """The run, scene or system cannot be extended; the message names the file and the problem."""


def read_old_plan(run_dir: Path) -> tuple[dict[str, Any], dict[str, BaseGeometry]]:
    """The finished run's plan.json and its regions by edge name."""
    path = run_dir / "plan.json"
    try:
        plan = json.loads(path.read_text())
    except FileNotFoundError:
        raise ExtensionError(f"{path}: no such file (--run must be a finished run folder)") from None
    except (OSError, ValueError) as e:
        raise ExtensionError(f"{path}: not a readable plan ({type(e).__name__}: {e})") from None
    check_old_regions(path, plan)
    try:
        regions = {r["edge"]: shapely.union_all([polygon_from_ring(p[0]) for p in r["parts"]])
                   for r in plan["regions"]}
    except (ValueError, shapely.errors.GEOSException) as e:
        raise ExtensionError(f"{path}: a region's polygon is not a polygon ({type(e).__name__}: {e})") from None
    return plan, regions


def check_old_regions(path: Path, plan: Any) -> None:
    """ExtensionError naming ``path`` and the field, unless the plan's regions are what an extension
    reads and copies into the new run's plan (the viewer and the reports read them there): an edge
    name and camera names, finite ring coordinates of three points or more, a finite position."""
    def fail(where: str, problem: str) -> NoReturn:
        raise ExtensionError(f"{path}: {where}: {problem}")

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
        if not isinstance(parts, list) or not parts:
            fail(f"{where}.parts", "must be a non-empty list of polygons")
        for j, part in enumerate(parts):
            if not isinstance(part, list) or not part:
                fail(f"{where}.parts[{j}]", "must be a polygon: an outer ring, then any holes")
            for h, rng in enumerate(part):
                ring(f"{where}.parts[{j}][{h}]", rng)
        if "polygon" in r:
            ring(f"{where}.polygon", r["polygon"])
        if "position" in r and not (isinstance(r["position"], list) and len(r["position"]) == 2
                                    and all(_finite(v) for v in r["position"])):
            fail(f"{where}.position", f"must be a finite [x, y] (got {r['position']!r})")
        for k, d in enumerate(r.get("devices") or []):
            if not (isinstance(d, dict) and isinstance(d.get("device"), str)
                    and isinstance(d.get("cameras"), list) and all(isinstance(c, str) for c in d["cameras"])):
                fail(f"{where}.devices[{k}]", "must name its device and its cameras")


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
