"""``make_synthetic_scene``: render the survey of a synthetic world and write it as a COLMAP scene.

Images are rendered (in worker processes when asked) and written as they come; sparse points are
first hits of pixel-centre rays of the written images (traced for many views at once, in the
calling process), coloured with the exact shaded colour at that point. Each point's track lists
its source image and pixel plus every other view that sees it unoccluded (checked with the ray
caster), at its exact projection.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from multiprocessing.pool import Pool
from pathlib import Path

import numpy as np

from radiant._atomic import atomic_directory, atomic_path, check_output, write_json_atomic
from radiant.data.camera import Camera
from radiant.data.colmap import write_colmap_model
from radiant.data.synth.raycast import covisible_observations, render_image, trace_views
from radiant.data.synth.shading import AMBIENT, SKY_HORIZON, SKY_ZENITH, SUN_DIRECTION
from radiant.data.synth.survey import TEST_EVERY, held_out_views, plan_survey
from radiant.data.synth.world import SKY, SyntheticWorld

GENERATOR_VERSION = 2  # 2: split.json (line starts are not held out)

ProgressFn = Callable[[int, int, float], None]


def print_progress(done: int, total: int, elapsed: float) -> None:
    step = max(1, total // 20)
    if done == total or done % step == 0:
        print(f"synth: rendered {done}/{total} images ({elapsed:.1f} s)", file=sys.stderr, flush=True)


_WORKER_STATE: list[tuple[SyntheticWorld, Path, int, int]] = []  # per process: world, image dir, ss, seed


def _worker_init(world: SyntheticWorld, image_dir: Path, supersample: int, seed: int) -> None:
    _WORKER_STATE[:] = [(world, image_dir, supersample, seed)]


def _render_job(job: tuple[int, Camera, int]) -> tuple[int, np.ndarray]:
    """Render and write image ``i``; pick the pixels its points are sampled at: (i, uv [k, 2])."""
    i, cam, k = job
    world, image_dir, supersample, seed = _WORKER_STATE[0]
    img = render_image(world, cam, supersample=supersample)
    from PIL import Image

    with atomic_path(image_dir / cam.name) as tmp:
        # zlib level 1: a third of the default's time, files ~3 % larger (the textures are noisy)
        Image.fromarray(np.round(img * 255.0).astype(np.uint8)).save(tmp, format="PNG", compress_level=1)
    if k == 0:
        return i, np.zeros((0, 2))
    rng = np.random.default_rng([seed, 0x9017, i])
    pix = rng.choice(cam.width * cam.height, size=min(k, cam.width * cam.height), replace=False)
    return i, np.stack([pix % cam.width + 0.5, pix // cam.width + 0.5], axis=-1).astype(np.float64)


def _sample_points(
    world: SyntheticWorld, views: list[tuple[int, Camera, np.ndarray]]
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per view ``(i, camera, uv)``, the first hits of the rays through its sample pixels:
    (i, uv [k, 2], points [k, 3], colours [k, 3] u8) of the rays that hit. Many views are
    traced at once: a view's few dozen rays alone would cost mostly per-call overhead."""
    out: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    start = 0
    while start < len(views):
        stop, n = start, 0
        while stop < len(views) and (stop == start or n + len(views[stop][2]) <= 1 << 14):
            n += len(views[stop][2])
            stop += 1
        batch = views[start:stop]
        hits = trace_views(world, [(cam, uv) for _, cam, uv in batch])
        r0 = 0
        for i, _, uv in batch:
            sl = slice(r0, r0 + len(uv))
            r0 += len(uv)
            ok = hits["kind"][sl] != SKY
            out.append((i, uv[ok], hits["point"][sl][ok], np.round(hits["rgb"][sl][ok] * 255.0).astype(np.uint8)))
        start = stop
    return out


def _covis_job(
    job: tuple[list[tuple[int, Camera]], np.ndarray, np.ndarray],
) -> list[tuple[np.ndarray, np.ndarray]]:
    cams, pts, source = job
    world = _WORKER_STATE[0][0]
    return covisible_observations(world, [c for _, c in cams], pts, source, [i for i, _ in cams])


@contextmanager
def render_workers(world: SyntheticWorld, image_dir: Path, supersample: int, seed: int, workers: int,
                   n_jobs: int) -> Iterator[tuple[Pool | None, int]]:
    """``(pool, n_workers)`` for :func:`render_views` and :func:`covisible_points`: a spawned pool of
    at most ``workers`` processes (no more than ``n_jobs``), or None where one process suffices (this
    one, set up likewise); the pool is stopped when the block ends."""
    n_workers = max(1, min(int(workers), n_jobs))
    pool = None
    if n_workers == 1:
        _worker_init(world, image_dir, supersample, seed)
    else:
        import multiprocessing as mp

        from radiant._workers import ctrl_c_left_to_this_process

        # spawn, not fork: the parent may hold OpenMP/torch threads that a fork would break. The workers
        # leave Ctrl-C to this process, which stops the pool: a terminal sends it to the whole process
        # group, and each worker printed a traceback of its own under the command's one line
        with ctrl_c_left_to_this_process():
            pool = mp.get_context("spawn").Pool(
                n_workers, initializer=_worker_init, initargs=(world, image_dir, supersample, seed))
    try:
        yield pool, n_workers
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def render_views(world: SyntheticWorld, jobs: Sequence[tuple[int, Camera, int]], pool: Pool | None,
                 report: ProgressFn | None, started: float,
                 ) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Render and write each job's image ``(i, camera, k)`` on ``pool`` (or here), reporting progress
    (seconds since ``started``), and sample ``k`` points from each: ``(i, uv, points, colours)`` in
    the order of ``i``."""
    cams = {i: cam for i, cam, _ in jobs}
    rendered = map(_render_job, jobs) if pool is None else pool.imap_unordered(_render_job, jobs, chunksize=4)
    rendered_uv: list[tuple[int, np.ndarray]] = []
    for k, res in enumerate(rendered):
        rendered_uv.append(res)
        if report is not None:
            report(k + 1, len(jobs), time.perf_counter() - started)
    rendered_uv.sort(key=lambda r: r[0])
    return _sample_points(world, [(i, cams[i], uv) for i, uv in rendered_uv])


def covisible_points(cameras: Sequence[Camera], pts: np.ndarray, source: np.ndarray, pool: Pool | None,
                     n_workers: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each camera, in order, the (uv, point ids) of the points of ``pts`` it sees besides its own
    samples (``source``: the camera each point was sampled from), in chunks of cameras, on ``pool``
    (or in this process): the workers of :func:`render_workers`."""
    chunk = max(1, math.ceil(len(cameras) / (4 * n_workers)))
    jobs = [([(i, cameras[i]) for i in range(c0, min(len(cameras), c0 + chunk))], pts, source)
            for c0 in range(0, len(cameras), chunk)]
    parts = map(_covis_job, jobs) if pool is None else pool.imap(_covis_job, jobs)
    return [entry for part in parts for entry in part]


def check_scene_output(out: Path) -> None:
    """ValueError unless ``out`` can receive a synthetic scene: new, an empty folder, or one holding a
    synthetic scene (base or extension) to replace; a folder of anything else is never emptied."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: output path exists and is not a folder")
    check_output(out, "--out", folder=True, replaced=True)  # (atomic_directory: written beside it)
    if out.is_dir() and any(out.iterdir()) and not _is_synthetic_scene(out):
        raise ValueError(f"{out}: the folder is not empty and holds no synthetic scene to replace; "
                         f"give a new or empty folder")


def _is_synthetic_scene(folder: Path) -> bool:
    """Whether ``folder`` holds a scene this package wrote (its scene.json says so)."""
    import json

    try:
        return json.loads((folder / "scene.json").read_text()).get("generator") == "radiant.data.synth"
    except (OSError, ValueError, AttributeError):
        return False


def make_synthetic_scene(
    out_dir: str | Path,
    *,
    seed: int = 0,
    cameras: int = 200,
    width: int = 160,
    height: int = 120,
    binary: bool = False,
    extent: float = 50.0,
    points: int = 10000,
    tilt_deg: float = 30.0,
    hfov_deg: float = 60.0,
    min_altitude: float = 40.0,
    supersample: int = 2,
    workers: int = 1,
    progress: bool | ProgressFn = False,
) -> Path:
    """Generate the synthetic aerial scene into ``out_dir`` (created) and return it.

    Writes ``images/img_NNNNN.png``, ``sparse/0/{cameras,images,points3D}.txt`` (``.bin``
    with ``binary=True``), ``split.json`` (the test views, :func:`held_out_views`) and
    ``scene.json``. Deterministic for a given set of arguments.
    ``points`` sparse points are split evenly over the images. ``workers`` > 1 renders in
    that many processes (same output). ``progress``: True prints to stderr, or a callable
    ``(done, total, seconds)``.
    """
    if points < 0:
        raise ValueError(f"synthetic scene: points must be >= 0, got {points}")
    if supersample < 1:
        raise ValueError(f"synthetic scene: supersample must be >= 1, got {supersample}")
    out = Path(out_dir)
    check_scene_output(out)
    report: ProgressFn | None = print_progress if progress is True else (progress or None)
    t0 = time.perf_counter()
    world = SyntheticWorld.generate(seed, extent)
    survey = plan_survey(
        cameras,
        width,
        height,
        extent=extent,
        ground_z=world.h_max,
        tilt_deg=tilt_deg,
        hfov_deg=hfov_deg,
        min_altitude=min_altitude,
        seed=seed,
    )
    final = out
    # rendered into a fresh folder beside it, which replaces it when done: an interrupted run leaves
    # nothing half-written, and a rerun replaces the earlier scene whole
    with atomic_directory(final) as out:
        image_dir = out / "images"
        image_dir.mkdir(parents=True, exist_ok=True)
        per_image = [points // cameras + (1 if i < points % cameras else 0) for i in range(cameras)]
        jobs = [(i, cam, per_image[i]) for i, cam in enumerate(survey.cameras)]
        with render_workers(world, image_dir, supersample, seed, workers, cameras) as (pool, n_workers):
            results = render_views(world, jobs, pool, report, t0)
            all_pts: list[np.ndarray] = []
            all_cols: list[np.ndarray] = []
            observations: list[tuple[int, np.ndarray, np.ndarray]] = []
            next_id = 0
            for i, uv, pts_i, cols_i in results:
                ids = np.arange(next_id, next_id + len(pts_i))
                next_id += len(ids)
                all_pts.append(pts_i)
                all_cols.append(cols_i)
                observations.append((i, uv, ids))
            pts = np.concatenate(all_pts) if all_pts else np.zeros((0, 3))
            cols = np.concatenate(all_cols) if all_cols else np.zeros((0, 3), np.uint8)
            source = np.concatenate([np.full(len(ids), i) for i, _, ids in observations])
            covis = covisible_points(survey.cameras, pts, source, pool, n_workers)
        # per camera (results are in camera order): its own samples, then the other points it sees
        tracks = [
            (np.concatenate([uv, uv_more]), np.concatenate([ids, ids_more]))
            for (_, uv, ids), (uv_more, ids_more) in zip(observations, covis, strict=True)
        ]
        write_colmap_model(out / "sparse" / "0", survey.cameras, pts, cols, observations=tracks, binary=binary)
        meta = {
            "generator": "radiant.data.synth",
            "generator_version": GENERATOR_VERSION,
            "seed": seed,
            "extent": extent,
            "bounds": {
                "min": [-extent, -extent, round(world.h_min, 4)],
                "max": [
                    extent,
                    extent,
                    round(max([world.h_max] + [b.z_top + b.ridge for b in world.buildings]), 4),
                ],
            },
            "up": [0.0, 0.0, 1.0],
            "background": [0.0, 0.0, 0.0],
            "sky": "none visible (all rays hit the ground); a ray that escaped would get a gradient from "
            f"{SKY_HORIZON.tolist()} (horizon) to {SKY_ZENITH.tolist()} (zenith)",
            "test_split": f"split.json: every {TEST_EVERY}th camera in capture order, a flight line's first camera "
            "replaced by its second (radiant.data.synth.held_out_views)",
            "cameras": cameras,
            "width": width,
            "height": height,
            "supersample": supersample,
            "survey": {
                "strips": survey.strips,
                "per_strip": survey.per_strip,
                "altitude_above_terrain_max": survey.altitude,
                "tilt_deg": survey.tilt_deg,
                "hfov_deg": survey.hfov_deg,
            },
            "buildings": len(world.buildings),
            "points": int(len(pts)),
            "sun_direction": SUN_DIRECTION.tolist(),
            "ambient": AMBIENT,
            "format": "bin" if binary else "txt",
        }
        write_json_atomic(out / "split.json", {"test": held_out_views(survey)})
        write_json_atomic(out / "scene.json", meta)
    return final


def made_with(scene_dir: str | Path) -> tuple[int, int] | None:
    """(cameras, seed) of the synthetic scene :func:`make_synthetic_scene` wrote in ``scene_dir``,
    or None (none there, not whole, or not readable): what a caller that keeps a scene between runs
    compares with the scene it is asked for (the demo and the scalability experiment kept an earlier
    scene and reported it as the one asked for)."""
    root = Path(scene_dir)
    try:
        doc = json.loads((root / "scene.json").read_text())
        if not (root / "sparse" / "0").is_dir():
            return None
        return int(doc["cameras"]), int(doc["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None

