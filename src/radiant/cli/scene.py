"""``radiant scene``: make scenes. ``radiant scene synth`` writes the synthetic aerial scene."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("scene", help="make scenes (synthetic aerial scene)")
    sub = p.add_subparsers(dest="scene_command", metavar="SCENE_COMMAND")
    s = sub.add_parser(
        "synth",
        help="write the synthetic aerial scene (COLMAP layout)",
        description="Ray cast a procedural town on hilly terrain from a lawn-mower drone survey and write "
        "it as a COLMAP scene: images/, sparse/0/ (cameras, images, points3D) and scene.json.",
    )
    s.add_argument("--out", required=True, type=Path, help="output scene folder (created)")
    s.add_argument("--seed", type=int, default=0, help="world and survey seed (default 0)")
    s.add_argument("--cameras", type=_positive_int, default=200, help="number of views (default 200)")
    s.add_argument("--width", type=_positive_int, default=160, help="image width in pixels (default 160)")
    s.add_argument("--height", type=_positive_int, default=120, help="image height in pixels (default 120)")
    s.add_argument("--binary", action="store_true", help="write sparse/0/*.bin instead of *.txt")
    s.add_argument(
        "--points", type=int, default=10000, help="sparse points, split over the images (default 10000)"
    )
    s.add_argument(
        "--extent", type=float, default=50.0, help="half-size of the square ground area (default 50)"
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
        default=0.5,
        help="with --extend-of: new area and cameras as a fraction of BASE's (default 0.5)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=_run_synth)
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])


def _run_synth(args: argparse.Namespace) -> int:
    from radiant.data.synth import make_synthetic_scene

    t0 = time.perf_counter()
    if args.extend_of is not None:
        from radiant.data.synth.extend import extend_synthetic_scene

        out = extend_synthetic_scene(
            args.extend_of, args.out, fraction=args.fraction, workers=args.workers, progress=not args.quiet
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
