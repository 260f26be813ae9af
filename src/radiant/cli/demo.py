"""``radiant demo``: synthetic aerial scene, System 2, the whole hierarchy, merge vs aggregate."""

from __future__ import annotations

import argparse
from pathlib import Path


def demo_main(args: argparse.Namespace) -> int:
    import os

    from radiant.experiments.demo import run_demo

    if args.executor == "ray":  # the local Ray instance listens on loopback only
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

    if args.steps_per_image < 1:
        raise ValueError(f"--steps-per-image must be at least 1, got {args.steps_per_image}")
    if not args.steps_scaler > 0:
        raise ValueError(f"--steps-scaler must be positive, got {args.steps_scaler}")
    if args.cameras < 16:
        raise ValueError(f"--cameras must be at least 16, got {args.cameras}")
    run_demo(Path(args.out), cameras=args.cameras, steps_per_image=args.steps_per_image,
             steps_scaler=args.steps_scaler, epochs=args.epochs,
             downscale=args.downscale,
             system=args.system, seed=args.seed, num_threads=args.threads, progress=not args.no_progress,
             executor=args.executor)
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from radiant.experiments.demo import DEMO_CAMERAS, add_size_options

    p = subparsers.add_parser(
        "demo", help="the embedded default: synthetic scene, plan, hierarchy, evaluation, report",
        description="Makes the synthetic aerial scene in DIR/scene, plans it with System 2, runs the hierarchy "
                    "(every role a Ray actor on a local Ray instance, or in this process with --executor local), evaluates, compares merge with aggregate and writes DIR/{report.md, metrics.json, "
                    "latency.json, plan.json, global.ply} with figures.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cameras", type=int, default=DEMO_CAMERAS, help=f"synthetic cameras, at least 16 (default {DEMO_CAMERAS})")
    add_size_options(p)
    p.add_argument("--system", default="system2", help="system file or shipped name (default system2)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--executor", choices=("ray", "local"), default="ray",
                   help="ray: every role a Ray actor (default); local: every role in this process")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=demo_main)
