"""A plan.json read back (radiant extend, radiant view): damage is named, not a traceback."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from radiant.plan.plan_file import PlanFileError, read_plan_file
from radiant.runtime.extend_plan import ExtensionError, read_old_plan

RING = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]
PLAN: dict[str, Any] = {"planner": "radiant", "regions": [
    {"edge": "e0", "position": [5.0, 5.0], "polygon": RING, "parts": [[RING]], "cameras": ["a.png", "b.png"],
     "devices": [{"device": "e0-d0", "cameras": ["a.png", "b.png"]}]}]}


def _mutated(change: Any) -> dict[str, Any]:
    plan = copy.deepcopy(PLAN)
    change(plan["regions"][0] if callable(change) else plan)
    return plan


@pytest.mark.parametrize("change, field", [
    (lambda r: r.pop("cameras"), r" \(e0\)\.cameras: must be a list of image names"),
    (lambda r: r.update(cameras=None), r" \(e0\)\.cameras"),
    (lambda r: r.update(edge=5), r"\.edge: must be the edge's name"),
    (lambda r: r["parts"][0][0][0].__setitem__(0, math.nan), r"parts\[0\]\[0\]\[0\]: must be a finite \[x, y\]"),
    (lambda r: r.update(parts=[]), r"parts: must be a non-empty list"),
    (lambda r: r.update(polygon="abc"), r"polygon: must be a ring of three"),
    (lambda r: r.update(polygon=[[0, 0]]), r"polygon: must be a ring of three"),
    (lambda r: r.update(position=[math.nan, 0.0]), r"position: must be a finite"),
    (lambda r: r["devices"][0].pop("device"), r"devices\[0\]: must name its device"),
    (lambda r: r.update(devices=None), r"devices: must be a list"),
])
def test_a_damaged_region_is_named(tmp_path: Path, change: Any, field: str) -> None:
    (tmp_path / "plan.json").write_text(json.dumps(_mutated(change)))
    with pytest.raises(PlanFileError, match=rf"plan\.json: regions\[0\].*{field}"):
        read_plan_file(tmp_path / "plan.json")
    with pytest.raises(ExtensionError, match=rf"plan\.json: regions\[0\].*{field}"):  # the extension says the same
        read_old_plan(tmp_path)


def test_no_regions_and_a_sound_plan(tmp_path: Path) -> None:
    (tmp_path / "plan.json").write_text(json.dumps({"regions": []}))
    with pytest.raises(ExtensionError, match=r"plan\.json: regions: must be a non-empty list"):
        read_old_plan(tmp_path)
    (tmp_path / "plan.json").write_text(json.dumps(PLAN))
    _plan, regions = read_old_plan(tmp_path)
    assert list(regions) == ["e0"] and regions["e0"].area == pytest.approx(100.0)


def test_an_idle_region_without_cameras_or_polygon_is_read(tmp_path: Path) -> None:
    """ARP may shrink a slow edge's region away: plan.json then holds it with no camera and no
    polygon, and `radiant extend` and `radiant view` read the plan (they refused it as damaged)."""
    plan = copy.deepcopy(PLAN)
    plan["regions"].append({"edge": "e1", "position": [20.0, 5.0], "polygon": [], "parts": [], "cameras": [],
                            "devices": [{"device": "e1-d0", "cameras": []}]})
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    assert [r["edge"] for r in read_plan_file(tmp_path / "plan.json")["regions"]] == ["e0", "e1"]
    _plan, regions = read_old_plan(tmp_path)
    assert regions["e0"].area == pytest.approx(100.0) and regions["e1"].is_empty
    plan["regions"][1]["cameras"] = ["c.png"]  # a region with cameras needs its polygon
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    with pytest.raises(PlanFileError, match=r"regions\[1\] \(e1\)\.parts: must be a non-empty list"):
        read_plan_file(tmp_path / "plan.json")


def test_a_missing_or_unreadable_plan(tmp_path: Path) -> None:
    with pytest.raises(ExtensionError, match=r"plan\.json: no such file \(--run must be a finished run folder\)"):
        read_old_plan(tmp_path)
    (tmp_path / "plan.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(PlanFileError, match=r"plan\.json: not a readable plan \(UnicodeDecodeError"):
        read_plan_file(tmp_path / "plan.json")
