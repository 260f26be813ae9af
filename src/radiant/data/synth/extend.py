"""A synthetic scene grown by a newly surveyed area east of it (issue 14): same town, same seed.

:func:`extend_synthetic_scene` copies every camera and image of a synthetic BASE scene unchanged
(names included) and adds a new lawn-mower survey over adjacent ground to the east:

* **Where the new cameras stand.** A finished run's plan tiles the old training cameras'
  bounding box plus a 2 % margin (``radiant.plan.geometry.scene_bounds``); the new cameras
  start :data:`CAMERA_GAP` of the old cameras' extent east of their bounding box, so none
  stands inside an old region. Their flight lines run north-south (heading ±y), so each
  camera's centre lies at the x of the ground it looks at; a line-along-x survey would put
  half the cameras ~26 m behind their targets, back inside the old bounds.
* **What the world looks like there.** The base world (:class:`SyntheticWorld` of the seed)
  already has terrain and roads far beyond the old area but only fields, meadows and forest
  there. :class:`ExtendedWorld` turns blocks east of ``town_x0`` into town (with buildings)
  where a hash says so, and keeps every other block and building of the base world. It sets
  ``town_x0`` to the farthest ground any old camera's frustum reaches (its image corners on
  the plane of the lowest terrain), so nothing any old image shows changes: rendering an old
  camera in the extended world gives its old image, and the old images stay consistent.
* **Test views.** BASE's test views stay test views; the new survey holds out its own with
  :func:`~radiant.data.synth.survey.held_out_views` (every ``test_every``-th new camera, BASE's 8
  by default; ``radiant experiment scalability`` holds out every 4th so that the new area has
  enough test views of its own).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, fields
from pathlib import Path
from typing import NoReturn

import numpy as np

from radiant._atomic import atomic_directory, write_json_atomic
from radiant.data.camera import Camera
from radiant.data.colmap import write_colmap_model
from radiant.data.synth.noise import hash01
from radiant.data.synth.raycast import pixel_rays
from radiant.data.synth.scene import (
    GENERATOR_VERSION,
    ProgressFn,
    check_scene_output,
    covisible_points,
    print_progress,
    render_views,
    render_workers,
)
from radiant.data.synth.survey import TEST_EVERY, Survey, held_out_views, view_matrix
from radiant.data.synth.world import TOWN, SyntheticWorld

CAMERA_GAP = 0.05
"""Gap between the old cameras' bounding box and the first new camera, as a fraction of the old
cameras' larger extent: over twice the plan's 2 % bounds margin, so no new camera stands in an
old region even with the survey's position jitter."""


@dataclass
class ExtendedWorld(SyntheticWorld):
    """The base world with town blocks (and their buildings) added east of ``town_x0``.

    A block becomes town only when it lies wholly east of ``town_x0`` (where no old camera
    sees) and its centre is west of ``x_max`` and within the old area's y range; the rule is the
    base world's (town likelier towards the centre), centred on the new area."""

    town_x0: float = math.inf
    x_max: float = -math.inf

    def block_kind(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        kind = super().block_kind(i, j)
        if not self.x_max > self.town_x0:
            return kind
        xs, ys = self.roads_x, self.roads_y
        ic = np.clip(i, 1, len(xs) - 1)
        jc = np.clip(j, 1, len(ys) - 1)
        west = xs[ic - 1]
        cx = (west + xs[ic]) / 2
        cy = (ys[jc - 1] + ys[jc]) / 2
        half = (self.x_max - self.town_x0) / 2
        r = np.hypot((cx - (self.town_x0 + half)) / half, cy / self.extent)
        u = hash01(i, j, salt=1000 + self.seed * 7)
        new_town = (west >= self.town_x0) & (cx < self.x_max) & (np.abs(cy) < self.extent)
        new_town &= (r < 0.9) & (u < 1.0 - 0.6 * r)
        return np.where(new_town, TOWN, kind)


#: The largest new area, as a fraction of the base survey's.
MAX_FRACTION = 4.0


def ground_reach_x(cameras: list[Camera], ground_z: float) -> float:
    """The largest x where any camera's frustum meets the plane ``z = ground_z`` (its image
    corners; the extreme of a convex footprint is at a corner). Beyond it no camera sees ground
    lying above that plane."""
    reach = -math.inf
    for cam in cameras:
        uv = np.array([[0.0, 0.0], [cam.width, 0.0], [0.0, cam.height], [cam.width, cam.height]])
        o, d = pixel_rays(cam, uv)
        if np.any(d[:, 2] >= -1e-9):
            raise ValueError(f"camera {cam.name} sees the horizon: its view has no bounded ground reach")
        t = (ground_z - o[:, 2]) / d[:, 2]
        reach = max(reach, float(np.max(o[:, 0] + t * d[:, 0])))
    return reach


def extend_world(base: SyntheticWorld, old_cameras: list[Camera], new_cameras: list[Camera]) -> ExtendedWorld:
    """The base world with a town over the ground only ``new_cameras`` see."""
    town_x0 = ground_reach_x(old_cameras, base.h_min)
    x_max = ground_reach_x(new_cameras, base.h_min)
    kw = {f.name: getattr(base, f.name) for f in fields(base) if f.init}
    world = ExtendedWorld(**kw, town_x0=town_x0, x_max=x_max)
    rng = np.random.default_rng([base.seed, 0xE57E4D])
    E = base.extent
    world.buildings = list(base.buildings) + world._place_buildings(rng, area=(town_x0, x_max, -E, E))
    return world


def plan_extension_survey(
    n_cameras: int,
    like: Camera,
    *,
    x_start: float,
    x_span: float,
    y_span: float,
    altitude: float,
    ground_z: float,
    tilt_deg: float,
    first_index: int,
    seed: int,
) -> Survey:
    """North-south lawn-mower lines over ``[x_start, x_start + x_span] x [-y_span/2, y_span/2]``,
    the intrinsics of ``like``, the base survey's altitude and tilt; names continue at
    ``img_{first_index:05d}.png``. Camera centres keep the x of the ground they look at."""
    if n_cameras < 1:
        raise ValueError(f"synthetic extension: need at least 1 new camera, got {n_cameras}")

    def spacing_ratio(S: int) -> float:  # along-track spacing about half the across-track one
        m = max(n_cameras // S, 2)
        across = x_span / (S - 1) if S > 1 else 2 * x_span
        return abs(math.log((y_span / (m - 1)) / (0.5 * across)))

    S = min(range(1, n_cameras + 1), key=spacing_ratio)
    per = [n_cameras // S + (1 if i < n_cameras % S else 0) for i in range(S)]
    tilt = math.radians(tilt_deg)
    offset = altitude * math.tan(tilt)
    rng = np.random.default_rng([seed, 0xE57E])
    cams: list[Camera] = []
    idx = first_index
    for si in range(S):
        x = x_start + (x_span / 2 if S == 1 else x_span * si / (S - 1))
        heading = math.pi / 2 if si % 2 == 0 else -math.pi / 2
        m = per[si]
        ys = [0.0] if m == 1 else [-y_span / 2 + y_span * j / (m - 1) for j in range(m)]
        if heading < 0:
            ys = ys[::-1]
        for y_look in ys:
            psi = heading + rng.uniform(-0.04, 0.04)
            jitter = rng.uniform(-0.02, 0.02, 3) * np.array([x_span / max(S, 2), y_span / max(m, 2), altitude])
            jitter[0] = abs(jitter[0])  # never towards the old area
            C = np.array([x - offset * math.cos(psi), y_look - offset * math.sin(psi), ground_z + altitude]) + jitter
            th = tilt + rng.uniform(-0.03, 0.03)
            fwd = np.array([math.sin(th) * math.cos(psi), math.sin(th) * math.sin(psi), -math.cos(th)])
            right = np.array([math.sin(psi), -math.cos(psi), 0.0])
            R = np.stack([right, np.cross(fwd, right), fwd])
            cams.append(Camera(f"img_{idx:05d}.png", like.K.copy(), view_matrix(R, C), like.width, like.height))
            idx += 1
    return Survey(cams, S, per, float(altitude), float(tilt_deg), 0.0)


def between_views(survey: Survey, first_index: int) -> list[Camera]:
    """Test-only cameras halfway between consecutive cameras of each flight line (the later one's
    orientation), named on from ``img_{first_index:05d}.png``. A line's first pair is skipped, as
    :func:`~radiant.data.synth.survey.held_out_views` skips a line's first camera (it looks over
    ground outside the survey)."""
    out: list[Camera] = []
    idx = first_index
    start = 0
    for m in survey.per_strip:
        line = survey.cameras[start:start + m]
        start += m
        for a, b in zip(line[1:-1], line[2:], strict=True):
            out.append(Camera(f"img_{idx:05d}.png", b.K.copy(), view_matrix(b.R, 0.5 * (a.center + b.center)),
                              b.width, b.height))
            idx += 1
    return out


def _render_new(
    world: ExtendedWorld,
    cameras: list[Camera],
    n_old: int,
    old_points: np.ndarray,
    old_colors: np.ndarray,
    image_dir: Path,
    per_image: int,
    supersample: int,
    seed: int,
    workers: int,
    report: ProgressFn | None,
    no_points: frozenset[int] = frozenset(),
) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Render the new cameras (``cameras[n_old:]``) with make_synthetic_scene's workers, sample
    their points (none for the indices in ``no_points``: test-only views, whose pixels must not
    seed the sparse model); tracks of all points (old and new) in all views: (points, colours, tracks)."""
    import time

    t0 = time.perf_counter()
    jobs = [(i, cameras[i], 0 if i in no_points else per_image) for i in range(n_old, len(cameras))]
    with render_workers(world, image_dir, supersample, seed, workers, len(jobs)) as (pool, n_workers):
        results = render_views(world, jobs, pool, report, t0)
        new_pts = [r[2] for r in results]
        pts = np.concatenate([np.asarray(old_points, np.float64).reshape(-1, 3), *new_pts])
        cols = np.concatenate([np.asarray(old_colors, np.uint8).reshape(-1, 3), *[r[3] for r in results]])
        # old points' source views are not recorded: every view that sees one gets it in its track
        source = np.concatenate([np.full(len(old_points), -1), *[np.full(len(r[2]), r[0]) for r in results]])
        own: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        next_id = len(old_points)
        for i, uv, p, _ in results:
            own[i] = (uv, np.arange(next_id, next_id + len(p)))
            next_id += len(p)
        covis = covisible_points(cameras, pts, source, pool, n_workers)
    empty = (np.zeros((0, 2)), np.zeros(0, np.int64))
    tracks = []
    for i, (uv_more, ids_more) in enumerate(covis):
        uv, ids = own.get(i, empty)
        tracks.append((np.concatenate([uv, uv_more]), np.concatenate([ids, ids_more]).astype(np.int64)))
    return pts, cols, tracks


def check_base_meta(path: Path, meta: dict) -> None:
    """ValueError naming ``path`` and the field, unless BASE's scene.json holds what the extension
    regenerates its world from and copies (a damaged one was a KeyError or a ZeroDivisionError
    traceback, or was copied into the new scene as it was)."""
    def fail(field: str, problem: str) -> NoReturn:
        raise ValueError(f"{path}: {field}: {problem}")

    def number(field: str, value: object, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            fail(field, f"must be a finite number (got {value!r})")
        if positive and float(value) <= 0:
            fail(field, f"must be positive (got {value!r})")
        return float(value)

    version = meta.get("generator_version", 1)
    # a later generator's world would not match BASE here (version 2 changed only the split)
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= GENERATOR_VERSION:
        fail("generator_version", f"is {version!r}; this Radiant's generator is version {GENERATOR_VERSION} and "
                                  "renders the worlds of versions 1 to it")
    if isinstance(meta.get("seed"), bool) or not isinstance(meta.get("seed"), int):
        fail("seed", f"must be an integer (got {meta.get('seed')!r})")
    number("extent", meta.get("extent"), positive=True)
    survey = meta.get("survey")
    if not isinstance(survey, dict):
        fail("survey", "missing (the survey's altitude and tilt)")
    number("survey.altitude_above_terrain_max", survey.get("altitude_above_terrain_max"), positive=True)
    if not 0.0 <= number("survey.tilt_deg", survey.get("tilt_deg")) < 90.0:
        fail("survey.tilt_deg", f"must be in [0, 90) degrees (got {survey.get('tilt_deg')!r})")
    bounds = meta.get("bounds")
    for end in ("min", "max"):
        corner = bounds.get(end) if isinstance(bounds, dict) else None
        if not isinstance(corner, list) or len(corner) != 3:
            fail(f"bounds.{end}", f"must be [x, y, z] (got {corner!r})")
        for i, v in enumerate(corner):
            number(f"bounds.{end}[{i}]", v)
    for field, low in (("supersample", 1), ("points", 0), ("width", 1), ("height", 1)):
        value = meta.get(field)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < low):
            fail(field, f"must be an integer >= {low} (got {value!r})")
    if meta.get("format", "txt") not in ("txt", "bin"):
        fail("format", f"must be txt or bin (got {meta.get('format')!r})")


def extend_synthetic_scene(
    base_dir: str | Path,
    out_dir: str | Path,
    *,
    fraction: float = 0.5,
    test_every: int = TEST_EVERY,
    test_between: bool = False,
    workers: int = 1,
    progress: bool | ProgressFn = False,
) -> Path:
    """Write BASE plus a new survey east of it (``fraction`` times BASE's surveyed area and
    camera count) into ``out_dir`` (replaced once complete) and return it. The new survey holds
    out every ``test_every``-th of its cameras (:func:`~radiant.data.synth.survey.held_out_views`;
    BASE's rule by default); BASE's cameras, images and split are unchanged whatever it is.
    ``test_between``: also test-only cameras halfway between the new lines' consecutive cameras
    (:func:`between_views`; no training image is given up for them, and they seed no sparse point),
    so that the new area is scored on several times as many views."""
    from radiant.data import load_scene

    base_root = Path(base_dir)
    out = Path(out_dir)
    if not 0.0 < fraction <= MAX_FRACTION or not math.isfinite(fraction):
        raise ValueError(f"synthetic extension: fraction must be in (0, {MAX_FRACTION:g}], got {fraction}")
    meta_path = base_root / "scene.json"
    if base_root.is_file():
        raise ValueError(f"--extend-of {base_root}: is a file; give the scene's folder")
    if not base_root.is_dir():
        raise ValueError(f"--extend-of {base_root}: no such scene folder")
    if not meta_path.is_file():
        raise ValueError(f"--extend-of {base_root}: not a synthetic scene (no scene.json; only a scene made by "
                         "radiant scene synth can be extended by rendering its world further)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{meta_path}: not a readable scene.json ({e})") from None
    if not isinstance(meta, dict) or meta.get("generator") != "radiant.data.synth" or "extension" in meta:
        raise ValueError(f"{meta_path}: BASE must be a synthetic scene made by `radiant scene synth` (not an extension)")
    check_base_meta(meta_path, meta)
    if out.resolve() == base_root.resolve():
        raise ValueError(f"{out}: the extended scene must not replace its BASE")
    if base_root.resolve() in out.resolve().parents:  # BASE stays as it was, folders included
        raise ValueError(f"{out}: is inside BASE {base_root}, which the extension leaves unchanged: "
                         "give a folder outside it")
    check_scene_output(out)
    base = load_scene(base_root)
    seed, extent = int(meta["seed"]), float(meta["extent"])
    world0 = SyntheticWorld.generate(seed, extent)
    old = base.cameras
    centres = base.centers()
    lo, hi = centres[:, :2].min(axis=0), centres[:, :2].max(axis=0)
    span = float(max(hi - lo))
    n_new = max(1, round(fraction * len(old)))
    L = 2.0 * extent * 0.9  # the base survey's target span (plan_survey)
    survey = plan_extension_survey(
        n_new, old[0], x_start=float(hi[0]) + CAMERA_GAP * span, x_span=fraction * L, y_span=L,
        altitude=float(meta["survey"]["altitude_above_terrain_max"]), ground_z=world0.h_max,
        tilt_deg=float(meta["survey"]["tilt_deg"]), first_index=len(old), seed=seed)
    new_x = np.array([c.center[0] for c in survey.cameras])
    if new_x.min() <= float(hi[0]) + 0.02 * span:  # inside the old plan's bounds (scene_bounds)
        raise ValueError(f"{base_root}: a new camera would stand inside the old cameras' bounds")
    taken = {c.name for c in old} & {c.name for c in survey.cameras}
    if taken:
        raise ValueError(f"{base_root}: BASE already has images named like the new ones ({sorted(taken)[:3]})")
    held_new = held_out_views(survey, every=test_every)
    if set(held_new) >= {c.name for c in survey.cameras}:  # (radiant extend would find nothing to train)
        raise ValueError(f"synthetic extension: fraction {fraction:g} gives {len(survey.cameras)} new camera(s), "
                         f"all held out as test views: no new training image; use a larger fraction")
    world = extend_world(world0, old, survey.cameras)
    extra = between_views(survey, len(old) + len(survey.cameras)) if test_between else []
    per_image = max(0, round(int(meta.get("points", 0)) / max(len(old), 1)))
    with atomic_directory(out) as tmp:
        image_dir = tmp / "images"
        image_dir.mkdir(parents=True)
        for cam in old:  # unchanged, names included
            shutil.copy2(base.image_dir / cam.name, image_dir / cam.name)
        cameras = list(old) + survey.cameras + extra
        report: ProgressFn | None = print_progress if progress is True else (progress or None)
        pts, cols, tracks = _render_new(world, cameras, len(old), base.points, base.point_colors, image_dir,
                                        per_image, int(meta.get("supersample", 2)), seed, workers, report,
                                        no_points=frozenset(range(len(cameras) - len(extra), len(cameras))))
        fmt = str(meta.get("format", "txt"))
        write_colmap_model(tmp / "sparse" / "0", cameras, pts, cols, observations=tracks, binary=fmt == "bin")
        test = sorted(base.test_names) + held_new + [c.name for c in extra]
        write_json_atomic(tmp / "split.json", {"test": test})
        new_meta = dict(meta)
        new_meta.update(
            cameras=len(cameras), points=int(len(pts)), buildings=len(world.buildings),
            bounds={"min": meta["bounds"]["min"], "max": [
                float(world.x_max), meta["bounds"]["max"][1],
                round(max([world.h_max] + [b.z_top + b.ridge for b in world.buildings]), 4)]},
            extension={
                "base": str(base_root.resolve()), "fraction": fraction, "base_cameras": len(old),
                "test_every": int(test_every),
                "new_cameras": [c.name for c in survey.cameras], "test_between": [c.name for c in extra],
                "camera_x_start": float(hi[0]) + CAMERA_GAP * span,
                "town_x0": world.town_x0, "town_x_max": world.x_max,
                "survey": {"lines": "north-south", "strips": survey.strips, "per_strip": survey.per_strip},
            })
        write_json_atomic(tmp / "scene.json", new_meta)
    return out
