"""``radiant experiment``: the paper's experiments. ``fusion``: merge vs aggregate (Table III, Figs. 11-12)."""

from __future__ import annotations

import argparse
from pathlib import Path

from radiant.cli.run import add_run_options

FUSION_STEPS_SCALER = 0.015
"""Default device steps for the fusion experiment: 20,000 × 0.015 = 300 (see docs/experiments.md)."""
FUSION_DOWNSCALE = 2.0
"""Default image downscale of the fusion experiment (160×120 synthetic images -> 80×60)."""


def parse_epochs(text: str) -> list[int]:
    try:
        eps = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--epochs must be a comma-separated list of integers, got {text!r}") from None
    if not eps or min(eps) < 0:
        raise ValueError(f"--epochs must list counts >= 0, got {text!r}")
    return eps


def fusion_main(args: argparse.Namespace) -> int:
    from radiant.experiments.fusion import run_fusion
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.executor import RunConfig

    eps = parse_epochs(args.epochs)
    scaler = FUSION_STEPS_SCALER if args.steps_scaler is None else args.steps_scaler
    if not scaler > 0:
        raise ValueError(f"--steps-scaler must be positive, got {scaler}")
    cfg = RunConfig(scene=Path(args.scene), system=resolve_system_path(args.system), out=Path(args.out),
                    planner=args.planner, steps_scaler=scaler, iters=args.iters, downscale=args.downscale,
                    sfm_max_size=args.sfm_max_size, schedule=args.schedule, optimise=args.optimise, seed=args.seed, backend=args.backend, num_threads=args.threads,
                    with_lpips=not args.no_lpips, progress=not args.no_progress)
    run_fusion(cfg, eps, centralized=not args.no_centralized)
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("experiment", help="the paper's experiments (fusion)")
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    f = sub.add_parser(
        "fusion", help="merge vs aggregate, epoch sweep, centralized baseline (Table III, Figs. 11-12)",
        description="Plans with ARP, trains every device once, then builds the global model by merge, by "
                    "aggregate, by aggregate for each epoch count, and trains the centralized baseline; writes "
                    "OUT/{fusion.json, fusion.md, fig11_epochs.png, fig12_boundary.png}.")
    f.add_argument("--scene", required=True, help="scene folder")
    f.add_argument("--system", required=True, help="SYSTEM.yaml, or system1 / system2")
    f.add_argument("--out", required=True, help="output folder")
    f.add_argument("--epochs", default="0,1,2,5,10", help="aggregation epoch counts (default 0,1,2,5,10)")
    f.add_argument("--no-centralized", action="store_true", help="skip the centralized baseline")
    add_run_options(f, schedule_default="short", downscale_default=FUSION_DOWNSCALE)
    f.set_defaults(func=fusion_main)
