"""What ``radiant view`` shows: the models, the cameras and the regions of a PLY or a run folder.

A run folder (``radiant run --out RUNDIR``) holds ``global.ply``, ``plan.json`` (regions with
their polygons on the ground plane, and each device's cameras) and, when the run wrote them,
``edge_models/EDGE.ply``. The cameras come from the scene: ``--scene``, else the scene that
``plan.json`` records, else ``RUNDIR/scene`` (the layout ``radiant demo`` writes).

Nothing here starts a server; :mod:`radiant.view.server` draws what :func:`load_view_content`
returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from radiant.data import Camera, Scene, ground_basis, load_scene
from radiant.plan.plan_file import PlanFileError, read_plan_file

FloatArray = npt.NDArray[np.float64]
GLOBAL_MODEL = "global"
"""Label of a run's global model in the model switch (edge models are labelled by edge name)."""

# Region colours: matplotlib's tab10, written out so the viewer needs no matplotlib.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
UNPLANNED_COLOUR = (170, 170, 170)
"""Cameras the plan assigns to no device (held-out test views), and every camera without a plan."""


class ViewerError(Exception):
    """Input the viewer cannot show, or a server it cannot start; the message names the file or port."""


@dataclass(frozen=True)
class ShownCamera:
    """One camera as a frustum: pose, field of view and its place in the plan."""

    name: str
    position: FloatArray  # [3] centre
    wxyz: FloatArray  # [4] camera-to-world rotation (OpenCV axes: +z forward, +y down)
    fov: float  # vertical, radians
    aspect: float  # width / height
    edge: str | None = None
    device: str | None = None
    colour: tuple[int, int, int] = UNPLANNED_COLOUR


@dataclass(frozen=True)
class ShownRegion:
    """An edge's region: its outline lifted onto the ground, and its devices' colours."""

    edge: str
    rings: list[FloatArray]  # each [K, 3], closed (first point repeated last); outlines and holes
    colour: tuple[int, int, int]
    devices: dict[str, tuple[int, int]]  # device -> (cameras, index into device colours)
    device_colours: list[tuple[int, int, int]]
    cameras: int


@dataclass
class ViewContent:
    """Everything one ``radiant view`` shows."""

    models: dict[str, Path]
    """Label -> PLY file; the first is shown first."""
    source: Path
    cameras: list[ShownCamera] = field(default_factory=list)
    regions: list[ShownRegion] = field(default_factory=list)
    up: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    scene: Path | None = None
    notes: list[str] = field(default_factory=list)
    """What could not be shown and why (printed by the command, shown in the panel)."""


def device_colours(base: tuple[int, int, int], n: int) -> list[tuple[int, int, int]]:
    """``n`` shades of a region's colour, darker to lighter, one per device."""
    out = []
    for f in np.linspace(-0.45, 0.3, n) if n > 1 else [0.0]:  # not so light that they pass for grey
        c = np.asarray(base, dtype=np.float64)
        c = c * (1 + f) if f < 0 else c + (255 - c) * f
        out.append(tuple(int(round(v)) for v in np.clip(c, 0, 255)))
    return out  # type: ignore[return-value]


def rotation_to_wxyz(rot: FloatArray) -> FloatArray:
    """Unit quaternion (w first) of a rotation matrix [3, 3] (Shepperd's method)."""
    m = np.asarray(rot, dtype=np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    v = np.asarray(q)
    return v / np.linalg.norm(v)


def shown_camera(cam: Camera, edge: str | None = None, device: str | None = None,
                 colour: tuple[int, int, int] = UNPLANNED_COLOUR) -> ShownCamera:
    fov = 2.0 * math.atan(cam.height / (2.0 * float(cam.K[1, 1])))
    return ShownCamera(cam.name, cam.center, rotation_to_wxyz(cam.R.T), fov, cam.width / cam.height,
                       edge, device, colour)


def ground_height(scene: Scene) -> float:
    """Height of the ground along ``up``: the median of the sparse points, else 0 (the
    cameras' plane minus their spread would be a guess)."""
    if len(scene.points):
        return float(np.median(scene.points.astype(np.float64) @ scene.up))
    return 0.0


def lift_ring(ring: Any, up: FloatArray, height: float, where: str) -> FloatArray:
    """Ground coordinates [K, 2] of a polygon ring -> 3D points [K+1, 3] on the ground, closed."""
    xy = np.asarray(ring, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3 or not np.all(np.isfinite(xy)):
        raise ViewerError(f"{where}: a region polygon must be 3 or more finite [x, y] points")
    basis = ground_basis(up)
    pts = xy @ basis + height * np.asarray(up, dtype=np.float64)
    return np.concatenate([pts, pts[:1]], axis=0)


def _read_plan(path: Path) -> dict[str, Any]:
    try:
        return read_plan_file(path)
    except PlanFileError as e:
        raise ViewerError(str(e)) from None


def plan_regions(plan: dict[str, Any], scene: Scene, where: Path) -> tuple[list[ShownRegion], list[ShownCamera]]:
    """Regions of ``plan`` on the scene's ground, and every scene camera coloured by its device."""
    height = ground_height(scene)
    regions: list[ShownRegion] = []
    owner: dict[str, tuple[str, str, tuple[int, int, int]]] = {}
    for m, r in enumerate(plan["regions"]):
        base = PALETTE[m % len(PALETTE)]
        shades = device_colours(base, len(r["devices"]))
        devices: dict[str, tuple[int, int]] = {}
        for j, d in enumerate(r["devices"]):
            devices[d["device"]] = (len(d["cameras"]), j)
            for name in d["cameras"]:
                owner[str(name)] = (r["edge"], d["device"], shades[j])
        parts = r["parts"]  # checked by read_plan_file
        rings = [lift_ring(ring, scene.up, height, f"{where} region {r['edge']}") for part in parts for ring in part]
        regions.append(ShownRegion(r["edge"], rings, base, devices, shades,
                                   sum(n for n, _ in devices.values())))
    unknown = sorted(set(owner) - set(scene.names))
    if unknown:
        raise ViewerError(f"{where}: the plan names {len(unknown)} camera(s) that scene {scene.root} does not have "
                          f"(first: {unknown[:3]}); is --scene the scene this run was made from?")
    cameras = [shown_camera(c, *owner[c.name]) if c.name in owner else shown_camera(c) for c in scene.cameras]
    return regions, cameras


def _scene_of_run(run: Path, plan: dict[str, Any] | None, scene: Path | None, notes: list[str]) -> Path | None:
    if scene is not None:
        return scene
    recorded = plan.get("scene") if plan else None
    if isinstance(recorded, str):
        p = Path(recorded)
        p = p if p.is_absolute() else run / p
        if p.exists():
            return p
        notes.append(f"the run's scene {recorded} is not there; give --scene to see the cameras")
        return None
    if (run / "scene").is_dir():
        return run / "scene"
    notes.append("the run records no scene; give --scene to see the cameras and regions")
    return None


def load_view_content(target: str | Path, scene: str | Path | None = None) -> ViewContent:
    """What to show for ``target`` (a 3DGS ``.ply`` or a run folder), with the cameras of
    ``scene`` (default: the run's own). Raises :class:`ViewerError` or FileNotFoundError naming
    the file and the problem."""
    target = Path(target)
    scene_path = None if scene is None else Path(scene)
    if scene_path is not None and not scene_path.exists():
        raise FileNotFoundError(f"scene {scene_path} not found")
    notes: list[str] = []
    plan: dict[str, Any] | None = None
    if target.is_file():
        if target.suffix.lower() != ".ply":
            raise ViewerError(f"{target}: not a .ply model or a run folder")
        content = ViewContent({target.stem: target}, target)
    elif target.is_dir():
        if not (target / "global.ply").is_file():
            raise ViewerError(f"{target}: not a run folder (no global.ply); give a .ply model or a RUNDIR "
                              "that radiant run wrote")
        models = {GLOBAL_MODEL: target / "global.ply"}
        for p in sorted((target / "edge_models").glob("*.ply")):
            models[p.stem if p.stem != GLOBAL_MODEL else f"edge {p.stem}"] = p  # an edge may be called "global"
        if len(models) == 1:
            notes.append("no edge models in this run folder (edge_models/*.ply); only the global model")
        content = ViewContent(models, target)
        if (target / "plan.json").is_file():
            plan = _read_plan(target / "plan.json")
        else:
            notes.append(f"{target / 'plan.json'} is missing: no regions")
        scene_path = _scene_of_run(target, plan, scene_path, notes)
    else:
        raise FileNotFoundError(f"{target} not found")
    content.notes = notes
    if scene_path is None:
        return content
    sc = load_scene(scene_path)
    content.scene, content.up = scene_path, np.asarray(sc.up, dtype=np.float64)
    if plan is not None:
        content.regions, content.cameras = plan_regions(plan, sc, target / "plan.json")
    else:
        content.cameras = [shown_camera(c) for c in sc.cameras]
    return content
