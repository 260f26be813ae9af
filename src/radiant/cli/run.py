"""``radiant run``: the whole hierarchy (plan -> devices -> edges -> cloud -> evaluate -> export).

The options are :class:`~radiant.runtime.config.RunConfig`'s fields; their help is the fields'
attribute docstrings.
"""

from __future__ import annotations

import argparse
import ast
import functools
from pathlib import Path
from typing import Any

from radiant.cli import option_named
from radiant.cli._lists import integers

#: ``radiant.aggregate.strategy.FUSION_MODES``, spelled out: importing it loads torch (a test checks they agree)
FUSION_CHOICES = ("aggregate", "merge", "merge-footprint")

HELP = "run the whole hierarchy (Ray actors, or --executor local in this process)"


@functools.cache
def run_config_docs() -> dict[str, str]:
    """``{field: docstring}`` of ``RunConfig``, read from ``radiant/runtime/config.py`` as text.

    Importing :mod:`radiant.runtime` loads torch (seconds), and ``radiant plan -h``, which shares
    these options, must start at once; the text is what ``runtime.config.field_docs`` reads too
    (a test checks that both agree)."""
    source = Path(__file__).resolve().parents[1] / "runtime" / "config.py"
    tree = ast.parse(source.read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "RunConfig")
    docs: dict[str, str] = {}
    for a, b in zip(cls.body, cls.body[1:], strict=False):
        if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _doc(name: str, default: Any = None) -> str:
    text = run_config_docs().get(name, "")
    return f"{text} (default {default})" if default is not None else text


def add_run_options(p: argparse.ArgumentParser, *, schedule_default: str = "short",
                    downscale_default: float = 1.0, steps_scaler_default: float = 1.0) -> None:
    """The training and fusion options shared by ``radiant run`` and the experiments."""
    p.add_argument("--planner", choices=("radiant", "even"), default="radiant", help=_doc("planner", "radiant"))
    add_job_options(p, schedule_default=schedule_default, downscale_default=downscale_default,
                    steps_scaler_default=steps_scaler_default)
    p.add_argument("--seed", type=int, default=0, help=_doc("seed", 0))
    p.add_argument("--no-lpips", action="store_true", help="skip LPIPS (reported as null with the reason)")
    p.add_argument("--no-progress", action="store_true", help="no per-step progress bars")


def add_job_options(p: argparse._ActionsContainer, *, schedule_default: str = "short",
                    downscale_default: float = 1.0, steps_scaler_default: float = 1.0) -> None:
    """What a device's training and a fusion's work depend on (so a calibration's key does too):
    ``radiant run``'s options that ``radiant plan --calibrate`` shares. (``--steps-scaler`` parses to
    None when not given: the command applies ``steps_scaler_default``, which its help states.)"""
    p.add_argument("--steps-scaler", type=float, default=None, help=_doc("steps_scaler", steps_scaler_default))
    p.add_argument("--iters", type=int, default=20_000, help=_doc("iters", 20000))
    p.add_argument("--schedule", choices=("paper", "short"), default=schedule_default,
                   help=_doc("schedule", schedule_default).replace("%", "%%"))
    p.add_argument("--downscale", type=float, default=downscale_default, help=_doc("downscale", downscale_default))
    p.add_argument("--sfm-max-size", type=int, default=1600, metavar="PX", help=_doc("sfm_max_size", 1600))
    p.add_argument("--sfm-fallback-per-image", type=int, default=1000, metavar="N",
                   help=_doc("sfm_fallback_per_image", 1000))
    p.add_argument("--optimise", choices=("all", "appearance"), default="all", help=_doc("optimise", "all"))
    p.add_argument("--aggregation", choices=("owned", "paper"), default="owned", help=_doc("aggregation", "owned"))
    p.add_argument("--fusion-adam", choices=("dense", "visible"), default="dense",
                   help=_doc("fusion_adam", "dense").replace("%", "%%"))
    p.add_argument("--threads", type=int, default=None, help=_doc("num_threads"))
    p.add_argument("--backend", default="auto", help=_doc("backend", "auto"))


def parse_image_roots(items: list[str] | None) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for item in items or []:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            raise ValueError(f"--images-root {item!r}: expected DEVICE=DIR")
        out[name] = Path(folder)
    return out


#: RunConfig fields whose option has another destination (``option_named``).
OPTION_DESTS = {"num_threads": "threads", "edge_mode": "edge_fusion", "cloud_mode": "cloud_fusion"}


def run_config_from_args(args: argparse.Namespace, out: Path | None = None) -> Any:
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.config import Fault, RunConfig

    run_dir = Path(out if out is not None else args.out)
    try:
        return RunConfig(
            scene=Path(args.scene), system=resolve_system_path(args.system), out=run_dir, planner=args.planner,
            steps_scaler=1.0 if args.steps_scaler is None else args.steps_scaler, iters=args.iters,
            epochs=args.epochs, edge_epochs=args.edge_epochs, cloud_epochs=args.cloud_epochs, downscale=args.downscale, sfm_max_size=args.sfm_max_size, sfm_fallback_per_image=args.sfm_fallback_per_image, edge_mode=args.edge_fusion, cloud_mode=args.cloud_fusion,
            schedule=args.schedule, optimise=args.optimise,
            aggregation=args.aggregation, fusion_adam=args.fusion_adam, seed=args.seed, backend=args.backend, num_threads=args.threads,
            with_lpips=not args.no_lpips, progress=not args.no_progress, executor=args.executor, address=args.address,
            checkpoint_every=args.checkpoint_every, retries=args.retries, on_device_failure=args.on_device_failure,
            faults=tuple(Fault.parse(f) for f in args.inject_fault or ()),
            image_roots=parse_image_roots(args.images_root), step_rule=args.step_rule,
            steps_per_image=args.steps_per_image, profile=args.profile,
            profile_cache=None if args.profile_cache is None else Path(args.profile_cache),
            profile_counts=parse_counts(args.profile_counts), recalibrate=args.recalibrate)
    except ValueError as exc:  # RunConfig names its fields: name the option the user gave instead
        raise ValueError(option_named(str(exc), args, renamed=OPTION_DESTS)) from None


def fill_from_run(args: argparse.Namespace, run_dir: Path) -> None:
    """``--scene`` and ``--system`` not given with ``--resume``: the run's own, from its plan.json (the
    other options are the command's; a device setting unlike the run's is named before its devices
    train again, ``Pipeline.clear_results``)."""
    import json

    path = run_dir / "plan.json"
    try:
        plan = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--resume {run_dir}: {path} is not readable ({exc})") from None
    for key in ("scene", "system"):
        if getattr(args, key) is None:
            value = plan.get(key) if isinstance(plan, dict) else None
            if not isinstance(value, str):
                raise ValueError(f"--resume {run_dir}: {path} does not record the run's {key} (written before "
                                 f"2026-12-25): give --{key}")
            setattr(args, key, value)


def parse_counts(text: str | None) -> tuple[int, ...]:
    """``--profile-counts 4,8,16`` -> (4, 8, 16)."""
    if not text:
        return ()
    counts = tuple(integers("--profile-counts", text, minimum=1))
    return counts


def add_epoch_options(p: argparse._ActionsContainer) -> None:
    """The aggregation epochs at the edges and the cloud (``radiant run`` and ``radiant extend``)."""
    p.add_argument("--epochs", type=int, default=None, help=_doc("epochs"))
    p.add_argument("--edge-epochs", type=int, default=None, help=_doc("edge_epochs"))
    p.add_argument("--cloud-epochs", type=int, default=None, help=_doc("cloud_epochs"))


def add_fusion_options(p: argparse._ActionsContainer) -> None:
    """How the edges and the cloud fuse (``radiant run`` and ``radiant plan --calibrate``)."""
    p.add_argument("--edge-fusion", choices=FUSION_CHOICES, default="aggregate",
                   help=_doc("edge_mode", "aggregate"))
    p.add_argument("--cloud-fusion", choices=FUSION_CHOICES, default=None, help=_doc("cloud_mode"))


def add_executor_option(p: argparse._ActionsContainer, help: str | None = None) -> None:
    p.add_argument("--executor", choices=("ray", "local"), default="ray", help=help or _doc("executor", "ray"))


def add_profile_options(p: argparse._ActionsContainer) -> None:
    """The step rule and the cost profile (shared by ``radiant run`` and ``radiant plan --calibrate``)."""
    p.add_argument("--step-rule", choices=("fixed", "per_image"), default="per_image",
                   help=_doc("step_rule", "per_image"))
    p.add_argument("--steps-per-image", type=int, default=220, help=_doc("steps_per_image", 220))
    p.add_argument("--profile-cache", default=None, metavar="DIR", help=_doc("profile_cache"))
    p.add_argument("--profile-counts", default=None, metavar="K,K,K", help=_doc("profile_counts"))
    p.add_argument("--recalibrate", action="store_true", help=_doc("recalibrate"))


def run_main(args: argparse.Namespace) -> int:
    import os

    from radiant.runtime.executor import make_executor
    from radiant.runtime.inputs import check_run_folder

    if args.executor == "ray" and args.address is None:  # a local instance listens on loopback only
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

    if args.resume is not None and args.out is not None and Path(args.resume) != Path(args.out):
        raise ValueError("give either --out RUNDIR or --resume RUNDIR (the same folder), not two folders")
    out = args.resume if args.resume is not None else args.out
    if out is None:
        raise ValueError("--out RUNDIR is required (or --resume RUNDIR)")
    if args.resume is not None and not Path(args.resume, "plan.json").is_file():
        raise ValueError(f"--resume {args.resume}: not a run folder (no plan.json); start it with --out")
    if args.resume is not None:
        fill_from_run(args, Path(args.resume))
    missing = [f"--{k}" for k in ("scene", "system") if getattr(args, k) is None]
    if missing:
        raise ValueError(f"the following arguments are required: {', '.join(missing)} (or --resume RUNDIR)")
    check_run_folder(Path(out))
    cfg = run_config_from_args(args, Path(out))
    ex = make_executor(cfg)
    try:
        ex.run()
    finally:
        ex.runner.shutdown()
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help=HELP,
        description="Plan, train every device, fuse at the edges and the cloud, evaluate and export: "
                    "RUNDIR/{plan.json, latency.json, metrics.json, global.ply, report.md}. Each role keeps its "
                    "work in RUNDIR as it goes (devices/, edges/, cloud/); the same command again, or --resume "
                    "RUNDIR, reuses finished devices and continues interrupted ones from their checkpoints.")
    p.add_argument("--scene", default=None, help=_doc("scene") + " (required, but with --resume: the run's)")
    p.add_argument("--system", default=None, help=_doc("system") + " (required, but with --resume: the run's)")
    p.add_argument("--out", default=None, help=_doc("out"))
    p.add_argument("--resume", default=None, metavar="RUNDIR", help="continue a stopped run in RUNDIR")
    add_epoch_options(p)
    add_fusion_options(p)
    add_executor_option(p)
    p.add_argument("--address", default=None, help=_doc("address"))
    p.add_argument("--checkpoint-every", type=int, default=None, help=_doc("checkpoint_every"))
    p.add_argument("--retries", type=int, default=2, help=_doc("retries", 2))
    p.add_argument("--on-device-failure", choices=("fail", "skip"), default="fail",
                   help=_doc("on_device_failure", "fail"))
    p.add_argument("--inject-fault", action="append", default=None, metavar="ROLE:NAME:step=K",
                   help=_doc("faults"))
    p.add_argument("--images-root", action="append", default=None, metavar="DEVICE=DIR", help=_doc("image_roots"))
    p.add_argument("--profile", default="calibrate", metavar="calibrate|assumed|PATH", help=_doc("profile", "calibrate"))
    add_profile_options(p)
    add_run_options(p)
    p.set_defaults(func=run_main)
