"""``radiant experiment``: the paper's experiments. ``fusion``: merge vs aggregate (Table III, Figs. 11-12);
``quality`` (Table II), ``latency`` (Figs. 9-10), ``convergence`` (Fig. 13) and ``paper`` (all of them,
report.json and report.html) share one folder of kept runs (docs/experiments.md)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from radiant.cli._lists import integers, names
from radiant.cli.run import add_run_options

FUSION_STEPS_SCALER = 0.015
"""Default device steps for the fusion experiment: 20,000 × 0.015 = 300 (see docs/experiments.md)."""
FUSION_DOWNSCALE = 2.0
"""Default image downscale of the fusion experiment (160×120 synthetic images -> 80×60)."""


def fusion_main(args: argparse.Namespace) -> int:
    from radiant._atomic import check_output
    from radiant.experiments.fusion import run_fusion
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.executor import RunConfig

    eps = integers("--epochs", args.epochs, minimum=0)
    scaler = FUSION_STEPS_SCALER if args.steps_scaler is None else args.steps_scaler
    if not scaler > 0:
        raise ValueError(f"--steps-scaler must be positive, got {scaler}")
    check_output(args.out, "--out", folder=True)
    check_experiment_scene(Path(args.scene))
    cfg = RunConfig(scene=Path(args.scene).resolve(), system=resolve_system_path(args.system), out=Path(args.out),
                    planner=args.planner, steps_scaler=scaler, iters=args.iters, downscale=args.downscale,
                    sfm_max_size=args.sfm_max_size, sfm_fallback_per_image=args.sfm_fallback_per_image,
                    schedule=args.schedule, optimise=args.optimise, aggregation=args.aggregation,
                    fusion_adam=args.fusion_adam, seed=args.seed, backend=args.backend, num_threads=args.threads,
                    with_lpips=not args.no_lpips, progress=not args.no_progress)
    result = run_fusion(cfg, eps, centralized=not args.no_centralized)
    return 3 if result["missing"] else 0


def check_experiment_folder(out: str, profile: str) -> None:
    """The output folder and the profile an experiment is given, checked before any of its work."""
    from radiant._atomic import check_output

    check_output(out, "--out", folder=True)
    if profile not in ("calibrate", "assumed"):
        if not Path(profile).is_file():
            raise ValueError(f"--profile {profile}: no such profiles file (or give calibrate or assumed)")
        from radiant.plan import load_profiles
        from radiant.runtime.profile_document import check_calibrated_fields

        check_calibrated_fields(load_profiles(profile).document, Path(profile))  # now, not after a baseline


def check_experiment_scene(scene: Path) -> None:
    """The scene an experiment is given, read before any of its work (a folder that is no scene
    failed inside the first lane, as a traceback, after the output folder was made)."""
    from radiant.data import load_scene

    if not scene.is_dir():
        raise ValueError(f"--scene {scene}: " + ("is a file; give a scene folder (COLMAP, transforms.json or "
                                                 "Mega-NeRF)" if scene.exists() else "no such scene folder"))
    load_scene(scene)  # a SceneError names the file and the problem


def settings_from_args(args: argparse.Namespace):
    from radiant._threads import threads_problem
    from radiant.experiments.scale import DEFAULT_SCALE, QUICK_SCALE, ExperimentSettings
    from radiant.plan.system import resolve_system_path

    systems = tuple(names("--systems", args.systems))
    for system in systems:
        resolve_system_path(system)  # an unknown name or a missing file, now
    stems = [Path(system).stem for system in systems]  # each system's runs go to OUT/runs/<its name>
    if len(set(stems)) < len(stems):
        same = sorted({s for s in stems if stems.count(s) > 1})
        raise ValueError(f"--systems: two systems named {', '.join(same)} (their runs would share OUT/runs/"
                         f"{same[0]}): rename one file")
    if (why := threads_problem(args.threads)) is not None:
        raise ValueError(f"--threads {why}")
    check_experiment_folder(args.out, args.profile)
    check_experiment_scene(Path(args.scene))
    jobs = getattr(args, "jobs", None)  # only `paper` has --jobs
    if jobs is None:
        jobs = min(len(systems) + 1, os.cpu_count() or 1) if args.experiment == "paper" else 1
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1 (got {jobs})")
    return ExperimentSettings(scene=Path(args.scene).resolve(), out=Path(args.out), scale=QUICK_SCALE if args.quick else DEFAULT_SCALE,
                              systems=systems, seed=args.seed, num_threads=args.threads, backend=args.backend,
                              with_lpips=not args.no_lpips, progress=not args.no_progress, profile=args.profile,
                              jobs=jobs)


def comparison_main(args: argparse.Namespace) -> int:
    import sys

    from radiant.runtime.pipeline import print_log

    settings = settings_from_args(args)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    if args.experiment == "paper":
        from radiant.experiments.paper import run_paper

        paper = run_paper(settings, print_log, sys.argv[1:])
        return 3 if paper["missing"] else 0
    from radiant.experiments.convergence import run_convergence
    from radiant.experiments.latency import run_latency
    from radiant.experiments.quality import run_quality

    doc = {"quality": run_quality, "latency": run_latency, "convergence": run_convergence}[args.experiment](settings, print_log)
    return 3 if doc.get("missing") else 0


COMPARISONS = {
    "quality": "Table II: PSNR/SSIM/LPIPS overall and on boundary views per method and system, privacy and scalability",
    "latency": "Figs. 9-10: end-to-end latency per method and system (predicted, emulated), Gantt chart, partitions",
    "convergence": "Fig. 13: ARP imbalance per iteration for each system",
    "paper": "all of the paper's experiments: report.json and an offline report.html",
}


def add_comparison_parser(sub: argparse._SubParsersAction, name: str) -> None:
    c = sub.add_parser(name, help=COMPARISONS[name], description=COMPARISONS[name] + ". Runs the methods it needs "
                       "(centralized 3DGS, even, radiant, Fed3DGS-style, the two merges) in OUT/runs/, reusing "
                       "finished ones; exit status 3 when a baseline could not run (the reason is in the outputs).")
    c.add_argument("--scene", required=True, help="scene folder")
    c.add_argument("--out", required=True, help="experiment folder (shared by quality, latency, convergence, paper)")
    c.add_argument("--systems", default="system1,system2", help="comma-separated systems (default system1,system2)")
    c.add_argument("--quick", action="store_true", help="first-look sizes (80x60, ~300 device steps, 3 epochs)")
    c.add_argument("--profile", default="calibrate", metavar="calibrate|assumed|PATH",
                   help="cost profile the plans use (default calibrate)")
    c.add_argument("--threads", type=int, default=None,
                   help="CPU threads per role (default: all cores, divided among --jobs)")
    if name == "paper":
        c.add_argument("--jobs", type=int, default=None,
                       help="processes training the experiment's stages at once (the scalability step, the "
                            "centralized model, each system's runs; default: one per core, at most one per "
                            "system plus one); the results do not depend on it")
    c.add_argument("--backend", default="auto", help="rasterizer backend (default auto)")
    c.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    c.add_argument("--no-lpips", action="store_true", help="skip LPIPS (reported as null with the reason)")
    c.add_argument("--no-progress", action="store_true", help="no per-step progress bars")
    c.set_defaults(func=comparison_main)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("experiment", help="the paper's experiments (fusion, quality, latency, convergence, paper)")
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
    add_run_options(f, schedule_default="short", downscale_default=FUSION_DOWNSCALE,
                    steps_scaler_default=FUSION_STEPS_SCALER)
    f.set_defaults(func=fusion_main)
    for name in COMPARISONS:
        add_comparison_parser(sub, name)
    add_scalability_parser(sub)


def scalability_main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from radiant.experiments.scalability import QUICK, ScalabilityConfig, run_scalability
    from radiant.experiments.scalability_report import quality_checks_met

    base = QUICK if args.quick else ScalabilityConfig()
    given = {k: getattr(args, k) for k in ("cameras", "fraction", "steps_per_image", "steps_scaler", "downscale",
                                           "epochs", "new_edges")
             if getattr(args, k) is not None}
    if given.get("cameras", base.cameras) < 8:
        raise ValueError(f"--cameras must be at least 8, got {given['cameras']}")
    for key in ("steps_scaler", "downscale", "fraction"):
        if not given.get(key, 1.0) > 0:
            raise ValueError(f"--{key.replace('_', '-')} must be positive, got {given[key]}")
    from radiant.data.synth.extend import MAX_FRACTION

    if given.get("fraction", base.fraction) > MAX_FRACTION:  # (found after the base scene was rendered)
        raise ValueError(f"--fraction must be at most {MAX_FRACTION:g}, got {given['fraction']}")
    check_experiment_folder(args.out, args.profile)
    if given.get("steps_per_image", base.steps_per_image) < 1:
        raise ValueError(f"--steps-per-image must be at least 1, got {given['steps_per_image']}")
    if given.get("new_edges", base.new_edges) < 1:
        raise ValueError(f"--new-edges must be at least 1, got {given['new_edges']}")
    if given.get("epochs", base.epochs) < 0:
        raise ValueError(f"--epochs must be at least 0, got {given['epochs']}")
    cfg = replace(base, **given, seed=args.seed, profile=args.profile, with_lpips=not args.no_lpips)
    doc = run_scalability(Path(args.out), cfg)
    return 0 if quality_checks_met(doc) else 4


def add_scalability_parser(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "scalability", help="a new area added to a finished run (radiant extend) against a full run from scratch",
        description="Makes a synthetic survey and a new area east of it, runs the base survey, extends the run over "
                    "the new area (radiant extend: only the new devices train, the cloud retrains near the seam), "
                    "runs the grown survey from scratch, and compares them on the same test views (old area, new "
                    "area, seam) and in emulated latency. Writes OUT/{scalability.json, scalability.md, plans.png}; "
                    "exit status 4 when a quality check fails.")
    c.add_argument("--out", required=True, help="experiment folder (scenes, systems and the three runs go here)")
    c.add_argument("--quick", action="store_true",
                   help="first-look sizes (64 cameras, 30 device steps per image at 80x60, 1 epoch)")
    c.add_argument("--cameras", type=int, default=None, help="base survey cameras (default 120)")
    c.add_argument("--fraction", type=float, default=None, help="new area / base area (default 0.5)")
    c.add_argument("--steps-per-image", type=int, default=None,
                   help="device steps per image it is given (per-image step rule; default 100)")
    c.add_argument("--steps-scaler", type=float, default=None,
                   help="every device's steps x this (default 1; --quick 0.3)")
    c.add_argument("--downscale", type=float, default=None, help="image downscale (default 1: 160x120)")
    c.add_argument("--epochs", type=int, default=None, help="aggregation epochs (default 3)")
    c.add_argument("--new-edges", type=int, default=None,
                   help="edges (two devices each) the extended system adds for the new area (default 1)")
    c.add_argument("--profile", default="calibrate", metavar="calibrate|assumed|PATH",
                   help="cost profile of the three plans (default calibrate: the base run measures this host once, "
                        "cached, and the extension and the full run use the same file)")
    c.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    c.add_argument("--no-lpips", action="store_true", help="skip LPIPS (reported as null with the reason)")
    c.set_defaults(func=scalability_main)
