"""``scene_from_images``: a folder of photos -> an undistorted COLMAP scene in GPS metres (``radiant
scene from-images``).

Phases: read (list the photos, check each opens, EXIF GPS), features (SIFT), match (pairs chosen
from the data), map (COLMAP's incremental mapper), align (GPS east-north-up metres, else the
estimated up on +z), undistort (PINHOLE images and model). Everything is written into a
temporary folder beside ``out`` that replaces it only when complete, so a failure leaves nothing
half-written. The scene::

    out/images/            undistorted photos (registered ones), same names
    out/sparse/0/          PINHOLE COLMAP model (binary), world = ENU metres when GPS-aligned
    out/colmap/database.db features and matches
    out/colmap/sparse/0/   the distorted model (the mapper's cameras) in the same world frame
    out/sfm.json           the summary (images, registered, points, reprojection_error, seconds, gps_aligned, ...)

This is the survey's preprocessing, the one place where all the photos meet (as the poses of the
paper's data sets were made); the privacy-preserving pipeline starts from its result.
"""

from __future__ import annotations

import logging
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from radiant._atomic import atomic_directory, check_output, write_json_atomic
from radiant._text import counted
from radiant.data.errors import SceneError
from radiant.sfm.from_images import mapping
from radiant.sfm.from_images.align import MIN_GPS_IMAGES, align_to_gps, is_collinear, level_by_estimated_up
from radiant.sfm.from_images.folder import list_photos, video_like
from radiant.sfm.from_images.gps import mean_fix, to_enu
from radiant.sfm.from_images.options import FromImagesOptions, choose_matcher

log = logging.getLogger("radiant.sfm.from_images")
PHASES = ("read", "features", "match", "map", "align", "undistort")


def _names(names: list[str], k: int = 10) -> str:
    return ", ".join(names[:k]) + (f" (and {len(names) - k} more)" if len(names) > k else "")


def _check_out(images: Path, out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise SceneError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise SceneError(out, "exists and is not empty (pass --overwrite to replace it)")
    src, dst = images.resolve(), out.resolve()
    if src == dst or dst in src.parents:
        raise SceneError(out, f"the scene folder would replace the photos' folder {images}")
    if src in dst.parents:  # a rerun would find the scene's undistorted images among the photos
        raise SceneError(out, f"is inside the photos' folder {images}: give a folder outside it")
    check_output(out, "--out", folder=True, replaced=True)  # (atomic_directory: written beside it)


def scene_from_images(
    images: str | Path,
    out: str | Path,
    options: FromImagesOptions | None = None,
    *,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Make the scene ``out`` from the photos in ``images`` and return ``sfm.json``'s content.

    Raises :class:`radiant.data.SceneError` naming the folder or file: no photos, unreadable
    files, no matched pair, nothing registered, too few registered (which were and which not).
    """
    opts = options or FromImagesOptions()
    images, out = Path(images), Path(out)
    say = progress or (lambda _msg: None)
    _check_out(images, out, overwrite)
    seconds: dict[str, float] = {}
    t_start = t0 = time.perf_counter()

    photos = list_photos(images)
    names = [p.name for p in photos]
    fixes = {p.name: p.gps for p in photos if p.gps is not None}
    matcher, why = choose_matcher(opts.matcher, len(photos), len(fixes) == len(photos), video_like(names))
    if matcher == "spatial" and len(fixes) < len(photos):
        raise SceneError(images, f"spatial matching needs EXIF GPS in every photo; {len(photos) - len(fixes)} have "
                                 f"none: {_names([n for n in names if n not in fixes])}")
    origin = mean_fix(list(fixes.values())) if fixes else None
    enu = dict(zip(fixes, to_enu(list(fixes.values()), origin), strict=True)) if origin is not None else {}
    seconds["read"] = time.perf_counter() - t0
    say(f"[1/6 read] {len(photos)} photos in {images}, {len(fixes)} with GPS; matching: {matcher} ({why}) "
        f"[{seconds['read']:.1f} s]")

    from radiant.sfm.stages import colmap_match, quiet_colmap, verified_pairs

    with atomic_directory(out) as tmp, quiet_colmap(opts.verbose):
        work = tmp / "colmap"
        work.mkdir()
        database = work / "database.db"
        t0 = time.perf_counter()
        say(f"[2/6 features] SIFT on {len(names)} photos ...")
        keypoints, n_cameras = mapping.extract_features(database, images, names, opts)
        seconds["features"] = time.perf_counter() - t0
        say(f"[2/6 features] {sum(keypoints.values()):,} SIFT keypoints ({min(keypoints.values()):,}–"
            f"{max(keypoints.values()):,} per photo, long side ≤ {opts.max_image_size} px), {n_cameras} camera(s) "
            f"{opts.camera_model} [{seconds['features']:.1f} s]")

        t0 = time.perf_counter()
        say(f"[3/6 match] {matcher} pairs ...")
        if enu:
            mapping.write_position_priors(database, enu)
        colmap_match(database, len(names), matcher, opts.sfm_options(matcher))
        n_pairs, n_matches = verified_pairs(database)
        seconds["match"] = time.perf_counter() - t0
        say(f"[3/6 match] {n_pairs} verified pairs, {n_matches:,} matches [{seconds['match']:.1f} s]")
        if n_pairs == 0:
            raise SceneError(images, f"no two photos could be matched ({matcher} pairs, 0 verified): the photos "
                                     "need overlapping views of a textured scene (or try another --matcher)")

        t0 = time.perf_counter()
        step = max(1, len(names) // 10)

        def on_image(k: int) -> None:
            if k % step == 0:
                say(f"[4/6 map] {counted(k, 'photo')} registered ({time.perf_counter() - t0:.0f} s)")

        models = mapping.incremental_mapping(database, images, work / "mapper", opts, on_image)
        seconds["map"] = time.perf_counter() - t0
        if not models or models[0].num_reg_images() == 0:
            raise SceneError(images, f"SfM registered none of the {len(names)} photos ({n_pairs} verified pairs): "
                                     "no initial pair could be reconstructed")
        rec = models[0]
        registered = mapping.registered_names(rec)
        others = [mapping.registered_names(m) for m in models[1:]]
        missing = [n for n in names if n not in set(registered)]
        needed = max(min(MIN_GPS_IMAGES, len(names)), math.ceil(opts.min_registered * len(names)))
        say(f"[4/6 map] {len(registered)} of {len(names)} photos registered, {rec.num_points3D():,} points, "
            f"mean reprojection error {rec.compute_mean_reprojection_error():.3f} px"
            + (f", {len(others)} smaller model(s) left aside" if others else "") + f" [{seconds['map']:.1f} s]")
        if len(registered) < needed:
            split = f"; {len(others)} other model(s) of {', '.join(str(len(o)) for o in others)} photos could " \
                    "not be joined to it" if others else ""
            raise SceneError(images, f"only {len(registered)} of {len(names)} photos registered (at least {needed} "
                                     f"needed): registered {_names(registered)}; not registered {_names(missing)}{split}")
        if missing:
            msg = f"{len(missing)} of {len(names)} photos not registered, left out of the scene: {_names(missing)}"
            if progress is None:  # (with progress output the line below says it; logging would say it twice)
                log.warning("%s: %s", images, msg)
            say(f"[4/6 map] warning: {msg}")
        shutil.rmtree(work / "mapper")

        t0 = time.perf_counter()
        gps_summary = _align(rec, registered, enu, opts)
        if origin is not None:
            gps_summary["origin"] = {"latitude": origin.latitude, "longitude": origin.longitude,
                                     "altitude": origin.altitude}
        seconds["align"] = time.perf_counter() - t0
        say(f"[5/6 align] {gps_summary['frame']} [{seconds['align']:.1f} s]")
        distorted = work / "sparse" / "0"
        distorted.mkdir(parents=True)
        rec.write_binary(str(distorted))

        t0 = time.perf_counter()
        from radiant.data.undistort import undistort_model

        undistort_model(distorted, images, registered, tmp / "undistorted")
        (tmp / "undistorted" / "images").rename(tmp / "images")
        (tmp / "sparse").mkdir()
        (tmp / "undistorted" / "sparse").rename(tmp / "sparse" / "0")
        shutil.rmtree(tmp / "undistorted")
        seconds["undistort"] = time.perf_counter() - t0
        say(f"[6/6 undistort] {len(registered)} PINHOLE images [{seconds['undistort']:.1f} s]")

        from radiant.data.load import load_scene

        loaded = load_scene(tmp, test_every=0)  # what we wrote reads back as a scene
        assert len(loaded.cameras) == len(registered)
        seconds["total"] = time.perf_counter() - t_start
        summary: dict[str, Any] = {
            "images": len(names),
            "registered": len(registered),
            "points": int(rec.num_points3D()),
            "reprojection_error": float(rec.compute_mean_reprojection_error()),
            "seconds": seconds,
            "gps_aligned": bool(gps_summary["aligned"]),
            "gps": gps_summary,
            "unregistered": missing,
            "other_models": [len(o) for o in others],
            "matcher": matcher,
            "matcher_reason": why,
            "verified_pairs": n_pairs,
            "verified_matches": n_matches,
            "keypoints": sum(keypoints.values()),
            "cameras": mapping.camera_summary(rec),
            "undistorted_cameras": _intrinsics(loaded.cameras),
            "options": {"camera_model": opts.camera_model, "camera_mode": opts.camera_mode,
                        "max_image_size": opts.max_image_size, "max_features": opts.max_features,
                        "min_registered": opts.min_registered, "use_gps": opts.use_gps, "seed": opts.seed},
            "source": str(images.resolve()),
            "pycolmap": _pycolmap_version(),
        }
        write_json_atomic(tmp / "sfm.json", summary)
    say(f"wrote {out} ({summary['registered']}/{summary['images']} registered, {summary['points']:,} points, "
        f"{'GPS-aligned, metres' if summary['gps_aligned'] else 'not GPS-aligned'}; {seconds['total']:.1f} s)")
    return summary


def _align(rec: Any, registered: list[str], enu: dict[str, np.ndarray], opts: FromImagesOptions) -> dict[str, Any]:
    """Move ``rec`` into the GPS east-north-up frame (or level it by the estimated up); what was done."""
    import pycolmap

    images = {img.name: img for img in rec.images.values() if img.has_pose}
    with_gps = [n for n in registered if n in enu]
    info: dict[str, Any] = {"aligned": False, "images_with_gps": len(enu), "registered_with_gps": len(with_gps)}
    if opts.use_gps and len(with_gps) >= MIN_GPS_IMAGES and not is_collinear(np.stack([enu[n] for n in with_gps])):
        centers = np.stack([np.asarray(images[n].projection_center()) for n in with_gps])
        alignment = align_to_gps(centers, np.stack([enu[n] for n in with_gps]))
        rec.transform(pycolmap.Sim3d(alignment.transform.matrix()))
        info.update(aligned=True, **alignment.summary())
        info["frame"] = (f"GPS-aligned: east-north-up metres around the photos' mean position, {len(with_gps)} photos, "
                         f"residual RMS {info['residual_rms_m']:.2f} m (max {info['residual_max_m']:.2f} m)")
        return info
    if not opts.use_gps:
        info["reason"] = "GPS alignment turned off"
    elif len(with_gps) < MIN_GPS_IMAGES:
        info["reason"] = f"{len(with_gps)} registered photo(s) with GPS (need {MIN_GPS_IMAGES})"
    else:
        info["reason"] = "the GPS positions lie on one line (the roll about it is open)"
    centers = np.stack([np.asarray(images[n].projection_center()) for n in registered])
    forwards = np.stack([np.asarray(images[n].viewing_direction()) for n in registered])
    level = level_by_estimated_up(centers, forwards)
    rec.transform(pycolmap.Sim3d(level.matrix()))
    info["frame"] = f"not GPS-aligned ({info['reason']}): estimated up on +z, SfM's scale"
    return info


def _intrinsics(cameras: list[Any]) -> list[dict[str, Any]]:
    """The distinct PINHOLE intrinsics of the written scene, with how many photos have each."""
    counts: dict[tuple[int, int, float, float, float, float], int] = {}
    for c in cameras:
        key = (c.width, c.height, float(c.K[0, 0]), float(c.K[1, 1]), float(c.K[0, 2]), float(c.K[1, 2]))
        counts[key] = counts.get(key, 0) + 1
    return [{"width": k[0], "height": k[1], "fx": k[2], "fy": k[3], "cx": k[4], "cy": k[5], "images": n}
            for k, n in counts.items()]


def _pycolmap_version() -> str:
    import pycolmap

    return str(pycolmap.__version__)
