"""``radiant scene``: make scenes. ``radiant scene synth`` writes the synthetic aerial scene;
``radiant scene from-images`` makes one from a folder of photos (SfM, GPS alignment, undistortion)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from radiant.cli import option_named

#: ``scene synth``'s defaults for what an extension takes from BASE instead (given with --extend-of: an error).
SYNTH_DEFAULTS: dict[str, object] = {"seed": 0, "cameras": 200, "width": 160, "height": 120, "points": 10000,
                                     "extent": 50.0, "binary": False}


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("scene", help="make scenes (synthetic aerial scene, or from a folder of photos)")
    sub = p.add_subparsers(dest="scene_command", metavar="SCENE_COMMAND")
    s = sub.add_parser(
        "synth",
        help="write the synthetic aerial scene (COLMAP layout)",
        description="Ray cast a procedural town on hilly terrain from a lawn-mower drone survey and write "
        "it as a COLMAP scene: images/, sparse/0/ (cameras, images, points3D) and scene.json.",
    )
    s.add_argument("--out", required=True, type=Path, help="output scene folder (created)")
    d = SYNTH_DEFAULTS
    s.add_argument("--seed", type=int, default=d["seed"], help=f"world and survey seed (default {d['seed']})")
    s.add_argument("--cameras", type=_positive_int, default=d["cameras"], help=f"number of views (default {d['cameras']})")
    s.add_argument("--width", type=_positive_int, default=d["width"], help=f"image width in pixels (default {d['width']})")
    s.add_argument("--height", type=_positive_int, default=d["height"], help=f"image height in pixels (default {d['height']})")
    s.add_argument("--binary", action="store_true", help="write sparse/0/*.bin instead of *.txt")
    s.add_argument(
        "--points", type=int, default=d["points"], help=f"sparse points, split over the images (default {d['points']})"
    )
    s.add_argument(
        "--extent", type=float, default=d["extent"], help=f"half-size of the square ground area (default {d['extent']})"
    )
    s.add_argument(
        "--workers",
        type=_positive_int,
        default=min(2, os.cpu_count() or 1),
        help="rendering processes (default: min(2, CPU count))",
    )
    s.add_argument(
        "--extend-of",
        type=Path,
        default=None,
        metavar="BASE",
        help="copy the synthetic scene BASE unchanged and add a new survey east of it (issue 14); "
        "seed, size and renderer come from BASE",
    )
    s.add_argument(
        "--fraction",
        type=float,
        default=None,
        help="with --extend-of: new area and cameras as a fraction of BASE's (default 0.5)",
    )
    s.add_argument(
        "--test-between",
        action="store_true",
        help="with --extend-of: also test-only views halfway between the new lines' consecutive cameras",
    )
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=_run_synth)
    _add_from_images(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])


def _run_synth(args: argparse.Namespace) -> int:
    try:
        return _synth(args)
    except ValueError as exc:  # the generator names its parameters: name the command's options
        raise ValueError(option_named(str(exc), args, prefixes=("synthetic scene: ", "synthetic extension: "))) from None


def _synth(args: argparse.Namespace) -> int:
    from radiant.data.synth import make_synthetic_scene

    t0 = time.perf_counter()
    if args.extend_of is None and (args.fraction is not None or args.test_between):
        raise ValueError("--fraction and --test-between describe an extension: give --extend-of BASE with them")
    if args.extend_of is not None:
        from radiant.data.synth.extend import extend_synthetic_scene

        given = [f"--{k}" for k in ("cameras", "width", "height", "seed", "points", "extent", "binary")
                 if getattr(args, k) != SYNTH_DEFAULTS[k]]
        if given:  # the extension takes all of these from BASE (its new cameras: --fraction of BASE's)
            raise ValueError(f"{', '.join(given)}: an extension takes these from BASE's scene.json; leave them out "
                             "with --extend-of (--fraction sets the new cameras, as a share of BASE's)")

        out = extend_synthetic_scene(
            args.extend_of, args.out, fraction=0.5 if args.fraction is None else args.fraction, test_between=args.test_between, workers=args.workers,
            progress=not args.quiet,
        )
        print(f"wrote extended synthetic scene to {out} (BASE {args.extend_of}, {time.perf_counter() - t0:.1f} s)")
        return 0
    out = make_synthetic_scene(
        args.out,
        seed=args.seed,
        cameras=args.cameras,
        width=args.width,
        height=args.height,
        binary=args.binary,
        points=args.points,
        extent=args.extent,
        workers=args.workers,
        progress=not args.quiet,
    )
    print(
        f"wrote synthetic scene to {out} ({args.cameras} images {args.width}x{args.height}, "
        f"{time.perf_counter() - t0:.1f} s)"
    )
    return 0


def _add_from_images(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from radiant.sfm.from_images.options import CAMERA_MODELS, CAMERA_MODES, DEFAULT_SFM_MAX_IMAGE_SIZE
    from radiant.sfm.options import MATCHERS

    f = sub.add_parser(
        "from-images",
        help="a scene from a folder of photos: SfM (pycolmap), GPS alignment, undistortion",
        description="Structure from motion on a folder of photos (the survey's preprocessing, the one place "
        "where all photos meet): SIFT, matching chosen from the data, incremental mapping, the model aligned to "
        "the photos' EXIF GPS (east-north-up metres, +z up) where they carry it, else up estimated; undistorted "
        "to PINHOLE images and a COLMAP model. Writes SCENE/images, SCENE/sparse/0, SCENE/colmap (database, "
        "distorted model) and SCENE/sfm.json; nothing is left behind on failure.",
    )
    f.add_argument("--images", required=True, type=Path, help="folder of photos (JPEG, PNG, TIFF, ...)")
    f.add_argument("--out", required=True, type=Path, help="scene folder to write (must not exist or be empty)")
    f.add_argument("--matcher", choices=MATCHERS, default="auto",
                   help="pairs to match: spatial (EXIF GPS), sequential (by name), exhaustive; auto (default): "
                   "spatial when every photo has GPS, exhaustive up to 50 photos, sequential for video-frame "
                   "names, else exhaustive")
    f.add_argument("--camera-model", choices=CAMERA_MODELS, default="SIMPLE_RADIAL",
                   help="COLMAP camera model to estimate (default SIMPLE_RADIAL)")
    f.add_argument("--camera-mode", choices=CAMERA_MODES, default="auto",
                   help="photos sharing intrinsics: auto (per EXIF camera model, default), single, per_image")
    f.add_argument("--max-image-size", type=_positive_int, default=DEFAULT_SFM_MAX_IMAGE_SIZE,
                   help=f"long side SIFT sees, px (default {DEFAULT_SFM_MAX_IMAGE_SIZE}; the photos are "
                   "undistorted at full size)")
    f.add_argument("--max-features", type=_positive_int, default=8192, help="SIFT points per photo (default 8192; COLMAP keeps a point once per dominant "
                                                                   "orientation, so a photo may hold somewhat more keypoints)")
    f.add_argument("--min-registered", type=float, default=0.5,
                   help="fraction of the photos that must register, else an error (default 0.5)")
    f.add_argument("--no-gps", action="store_true", help="do not align to EXIF GPS (estimate up instead)")
    f.add_argument("--threads", type=_positive_int, default=None, help="COLMAP threads (default: every core)")
    f.add_argument("--seed", type=int, default=0, help="COLMAP's random seed (default 0)")
    f.add_argument("--overwrite", action="store_true", help="replace an existing, non-empty --out")
    f.add_argument("--verbose", action="store_true", help="let COLMAP's own log lines through")
    f.add_argument("--quiet", action="store_true", help="no progress output")
    f.set_defaults(func=_run_from_images)


def _run_from_images(args: argparse.Namespace) -> int:
    import sys

    from radiant.sfm.from_images import FromImagesOptions, scene_from_images

    options = FromImagesOptions(
        matcher=args.matcher, camera_model=args.camera_model, camera_mode=args.camera_mode,
        max_image_size=args.max_image_size, max_features=args.max_features, min_registered=args.min_registered,
        use_gps=not args.no_gps, num_threads=args.threads, seed=args.seed, verbose=args.verbose,
    )

    def progress(message: str) -> None:
        print(f"from-images: {message}", file=sys.stderr, flush=True)

    summary = scene_from_images(args.images, args.out, options, overwrite=args.overwrite,
                                progress=None if args.quiet else progress)
    print(f"wrote {args.out}: {summary['registered']} of {summary['images']} photos registered, "
          f"{summary['points']:,} points, reprojection error {summary['reprojection_error']:.3f} px, "
          f"{'GPS-aligned (metres, ENU)' if summary['gps_aligned'] else 'not GPS-aligned'}, "
          f"{summary['seconds']['total']:.1f} s (summary in {args.out / 'sfm.json'})")
    return 0
