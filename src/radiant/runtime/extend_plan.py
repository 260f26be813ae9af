"""The finished run an extension grows (``radiant extend``, issue 14): its plan.json and regions,
checked before anything of them is used or copied into the new run's plan."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import shapely
from shapely.geometry.base import BaseGeometry

from radiant.aggregate.regions import polygon_from_ring
from radiant.plan.plan_file import PlanFileError, read_plan_file


class ExtensionError(ValueError):
    """The run, scene or system cannot be extended; the message names the file and the problem."""


def read_old_plan(run_dir: Path) -> tuple[dict[str, Any], dict[str, BaseGeometry]]:
    """The finished run's plan.json (checked: :func:`radiant.plan.plan_file.check_plan_regions`)
    and its regions by edge name."""
    path = run_dir / "plan.json"
    if not path.exists():
        raise ExtensionError(f"{path}: no such file (--run must be a finished run folder)")
    try:
        plan = read_plan_file(path)
    except PlanFileError as e:
        raise ExtensionError(str(e)) from None
    try:
        regions = {r["edge"]: shapely.union_all([polygon_from_ring(p[0]) for p in r["parts"]])
                   for r in plan["regions"]}
    except (ValueError, shapely.errors.GEOSException) as e:
        raise ExtensionError(f"{path}: a region's polygon is not a polygon ({type(e).__name__}: {e})") from None
    return plan, regions
