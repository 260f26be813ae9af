"""A device's own point initialisation: SfM triangulation with its known poses (pycolmap), or a fallback.

``initialize_points`` is what a device runs before training (paper §III-A step (b)). It sees only
its own images and knows their poses. The images are written as PNG into a private temporary
folder, SIFT features are extracted and matched there, the matches are triangulated with the
given poses held fixed (pycolmap's point triangulator: the reconstruction is registered with our
cameras and poses, and its bundle adjustment refines only the points), the points are filtered
and coloured from the images, and the folder is removed. Nothing is written anywhere else and
nothing is sent anywhere. Where fewer than ``min_points`` points survive, points are sampled in
the cameras' frusta instead (``radiant.sfm.fallback``) and the result says so.

The stages are :mod:`radiant.sfm.stages` (pycolmap) and :mod:`radiant.sfm.export` (filters and
colours); the options, :class:`radiant.sfm.options.SfMOptions`.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Unpack

import numpy as np

from radiant.data import Camera
from radiant.sfm import stages
from radiant.sfm.export import filter_and_colour
from radiant.sfm.fallback import estimate_depth_range, sample_frusta
from radiant.sfm.options import SfMInputError, SfMKeywords, SfMOptions, choose_matcher
from radiant.sfm.result import InitResult

log = logging.getLogger(__name__)


@dataclass
class _SfmOutput:
    points: np.ndarray  # [P, 3] float32
    colors: np.ndarray  # [P, 3] uint8
    n_features: int = 0
    n_matches: int = 0
    n_verified_pairs: int = 0
    n_triangulated: int = 0
    matcher: str = "none"
    matching: str = "none"
    attempts: list[tuple[str, int, int]] = field(default_factory=list)  # (matching, verified pairs, points)
    error: str | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)


def _add_seconds(stage_seconds: dict[str, float], stage: str, seconds: float) -> None:
    stage_seconds[stage] = stage_seconds.get(stage, 0.0) + seconds


def _attempts_text(attempts: Sequence[tuple[str, int, int]]) -> str:
    return ", then ".join(f"{name} matching ({pairs} verified pairs, {points} points)" for name, pairs, points in attempts)


def _validate(cameras: Sequence[Camera], images: Sequence[np.ndarray]) -> None:
    if len(cameras) == 0:
        raise SfMInputError("initialize_points: no cameras given (need at least one camera and image)")
    if len(cameras) != len(images):
        raise SfMInputError(f"initialize_points: {len(cameras)} cameras but {len(images)} images")
    for i, (cam, image) in enumerate(zip(cameras, images, strict=True)):
        if not isinstance(cam, Camera):
            raise SfMInputError(f"initialize_points: camera {i} is a {type(cam).__name__}, not a radiant.data.Camera")
        where = f"initialize_points: image {i} (camera {cam.name!r})"
        # Camera validates itself on construction, but its arrays stay writable: check again.
        if not (np.all(np.isfinite(cam.K)) and np.all(np.isfinite(cam.viewmat))):
            raise SfMInputError(f"{where}: non-finite intrinsics or pose")
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            raise SfMInputError(f"{where}: expected an [H, W, 3] array, got shape {shape}")
        if image.shape[:2] != (cam.height, cam.width):
            raise SfMInputError(
                f"{where}: image is {image.shape[1]}x{image.shape[0]} but the camera is {cam.width}x{cam.height}"
            )
        if image.dtype == np.uint8:
            continue
        if not np.issubdtype(image.dtype, np.floating):
            raise SfMInputError(f"{where}: dtype {image.dtype} is neither uint8 nor float in [0, 1]")
        if not np.all(np.isfinite(image)):
            raise SfMInputError(f"{where}: image has non-finite values")
        lo, hi = float(image.min()), float(image.max())
        if lo < -1e-3 or hi > 1.0 + 1e-3:
            raise SfMInputError(f"{where}: float image values must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")


def _run_sfm(out: _SfmOutput, cameras: Sequence[Camera], images: Sequence[np.ndarray], root: Path,
             options: SfMOptions) -> None:
    """The pycolmap stages into ``out`` (filled as they go, so a failure part-way keeps the figures so far)."""
    import pycolmap

    image_dir = root / "images"
    database_path = root / "database.db"

    t0 = time.perf_counter()
    names = stages.write_images(image_dir, images)
    out.stage_seconds["write"] = time.perf_counter() - t0

    pycolmap.set_random_seed(options.seed)
    t0 = time.perf_counter()
    image_ids, camera_ids, out.n_features = stages.extract_features(
        database_path, image_dir, names, cameras, out.matcher, options)
    out.stage_seconds["extract"] = time.perf_counter() - t0
    reconstruction = stages.known_pose_reconstruction(database_path, names, cameras, image_ids, camera_ids)
    index_of = {image_id: i for i, image_id in enumerate(image_ids)}

    # "auto": COLMAP's matching first, pose-guided matching only if that left too few points.
    attempts = ["colmap", "guided"] if options.matching == "auto" else [options.matching]
    for attempt in attempts:
        track_length = options.track_length(attempt)
        t0 = time.perf_counter()
        n_pairs, n_matches = stages.match(database_path, cameras, image_ids, out.matcher, attempt, options)
        _add_seconds(out.stage_seconds, "match", time.perf_counter() - t0)
        if n_pairs == 0:
            out.attempts.append((attempt, 0, 0))
            continue

        t0 = time.perf_counter()
        triangulated = stages.triangulate(
            reconstruction, database_path, image_dir, root / f"sparse-{attempt}", track_length, options)
        _add_seconds(out.stage_seconds, "triangulate", time.perf_counter() - t0)

        t0 = time.perf_counter()
        points, colors = filter_and_colour(
            triangulated, cameras, images, index_of, min_track_length=track_length,
            max_reproj_error=options.max_reproj_error,
        )
        _add_seconds(out.stage_seconds, "filter", time.perf_counter() - t0)
        out.attempts.append((attempt, n_pairs, points.shape[0]))
        if points.shape[0] > out.points.shape[0]:
            out.points, out.colors = points, colors
            out.n_matches, out.n_verified_pairs = n_matches, n_pairs
            out.n_triangulated = triangulated.num_points3D()
            out.matching = attempt
        if out.points.shape[0] >= options.min_points:
            break
    if all(n_pairs == 0 for _, n_pairs, _ in out.attempts):
        out.error = "no image pair has verified matches"


def _select_points(
    sfm: _SfmOutput,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    options: SfMOptions,
    rng: np.random.Generator,
    start: float,
) -> InitResult:
    """The result: the triangulated points when at least ``min_points`` survived (a random
    ``max_points`` of them at most), else points sampled in the frusta beside the ones that did."""
    stage_seconds = dict(sfm.stage_seconds)
    n_sfm = sfm.points.shape[0]
    common = {
        "n_images": len(cameras),
        "n_features": sfm.n_features,
        "n_matches": sfm.n_matches,
        "n_verified_pairs": sfm.n_verified_pairs,
        "n_triangulated": sfm.n_triangulated,
        "matcher": sfm.matcher,
        "matching": sfm.matching,
    }
    max_points = options.max_points
    if n_sfm >= options.min_points and n_sfm > 0:
        points, colors = sfm.points, sfm.colors
        if max_points is not None and points.shape[0] > max_points:
            keep = np.sort(rng.choice(points.shape[0], size=max_points, replace=False))
            points, colors = points[keep], colors[keep]
        message = (
            f"triangulated {n_sfm} points from {len(cameras)} images "
            f"({sfm.n_features} features, {sfm.n_matches} verified matches over {sfm.n_verified_pairs} pairs, "
            f"{sfm.matcher} pairs, {sfm.matching} matching)"
        )
        if len(sfm.attempts) > 1:
            message += "; tried " + _attempts_text(sfm.attempts)
        if points.shape[0] < n_sfm:
            message += f"; kept a random {points.shape[0]} of them (max_points)"
        return InitResult(
            points=points,
            colors=colors,
            seconds=time.perf_counter() - start,
            method="sfm",
            message=message,
            n_sfm_points=points.shape[0],
            n_fallback_points=0,
            stage_seconds=stage_seconds,
            **common,  # type: ignore[arg-type]
        )

    t0 = time.perf_counter()
    reason = sfm.error or f"only {n_sfm} points triangulated (min_points={options.min_points})"
    if sfm.attempts:
        reason += "; tried " + _attempts_text(sfm.attempts)
    depth_range, depth_source = estimate_depth_range(cameras, sfm.points if n_sfm else None, options.fallback_depth)
    n_total = options.fallback_points
    if options.fallback_points_per_image is not None:
        n_total = min(n_total, options.fallback_points_per_image * len(cameras))
    n_total = max(n_total, options.min_points)
    if max_points is not None:
        n_total = min(n_total, max_points)
    keep_sfm = sfm.points, sfm.colors
    if n_sfm > n_total:  # only when max_points is below what triangulated
        keep = np.sort(rng.choice(n_sfm, size=n_total, replace=False))
        keep_sfm = sfm.points[keep], sfm.colors[keep]
    n_sample = n_total - keep_sfm[0].shape[0]
    sampled_points, sampled_colors = sample_frusta(cameras, images, n_sample, depth_range, rng)
    points = np.concatenate([keep_sfm[0], sampled_points]).astype(np.float32)
    colors = np.concatenate([keep_sfm[1], sampled_colors])
    stage_seconds["fallback"] = time.perf_counter() - t0
    message = (
        f"fallback: {reason}; sampled {n_sample} points in the frusta of {len(cameras)} cameras at depths "
        f"[{depth_range[0]:.4g}, {depth_range[1]:.4g}] (from {depth_source})"
        f" and kept {keep_sfm[0].shape[0]} triangulated points"
    )
    log.warning("SfM initialisation fell back to frustum sampling: %s", message)
    return InitResult(
        points=points,
        colors=colors,
        seconds=time.perf_counter() - start,
        method="fallback",
        message=message,
        n_sfm_points=keep_sfm[0].shape[0],
        n_fallback_points=n_sample,
        depth_range=depth_range,
        stage_seconds=stage_seconds,
        **common,  # type: ignore[arg-type]
    )


def initialize_points(
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],  # each [H, W, 3] float32 in [0, 1] or uint8
    options: SfMOptions | None = None,
    **overrides: Unpack[SfMKeywords],
) -> InitResult:
    """Coloured points for a device's Gaussians from its own images and known poses.

    ``options`` (default :class:`SfMOptions`'s defaults), with any field given as a keyword
    argument instead (``initialize_points(cams, images, matcher="spatial", num_threads=2)``).
    Triangulated points are kept when seen in at least ``min_track_length`` images, with a mean
    reprojection error of at most ``max_reproj_error`` pixels, and in front of every camera that
    sees them; their colour is the mean of the image colours at their observations.
    If fewer than ``min_points`` survive, ``max(fallback_points, min_points)`` points (at most
    ``fallback_points_per_image`` per camera where given, capped by ``max_points``) are sampled in the frusta (``radiant.sfm.fallback``), the surviving triangulated
    points are kept beside them, and ``method`` is ``"fallback"``.
    """
    start = time.perf_counter()
    _validate(cameras, images)
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(SfMOptions)})
    if unknown:
        raise TypeError(f"initialize_points: unknown option(s) {unknown} (the fields of radiant.sfm.SfMOptions)")
    opts = dataclasses.replace(options if options is not None else SfMOptions(), **overrides)
    matcher_used = choose_matcher(opts.matcher, len(cameras))
    rng = np.random.default_rng(opts.seed)
    root, cleanup = _work_folder(opts)
    try:
        if len(cameras) < 2:
            sfm = _SfmOutput(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), matcher="none")
            sfm.error = "a single image cannot be triangulated"
        else:
            sfm = _SfmOutput(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), matcher=matcher_used)
            with stages.quiet_colmap(opts.verbose):
                try:
                    _run_sfm(sfm, cameras, images, root, opts)
                except RuntimeError as error:  # pycolmap reports its failures as RuntimeError
                    sfm.points = np.zeros((0, 3), np.float32)
                    sfm.colors = np.zeros((0, 3), np.uint8)
                    sfm.error = f"pycolmap failed: {error}"
    finally:
        if cleanup:
            shutil.rmtree(root, ignore_errors=True)
    return _select_points(sfm, cameras, images, opts, rng, start)


def _work_folder(options: SfMOptions) -> tuple[Path, bool]:
    """The folder the stages work in, and whether to remove it afterwards: ``options.workdir``
    (kept; it must be empty or not exist) or a new private temporary folder."""
    if options.workdir is None:
        return Path(tempfile.mkdtemp(prefix="radiant-sfm-")), True  # mode 0700: private to this user
    root = Path(options.workdir)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise SfMInputError(f"initialize_points: workdir {root} must be an empty folder or not exist")
    root.mkdir(parents=True, exist_ok=True)
    return root, False
