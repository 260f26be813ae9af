"""``radiant plan``: partition a scene's cameras over a system's edges and devices.

Reads the cameras' ground positions from a COLMAP scene directory or a ``name,x,y`` CSV,
runs ARP + RTP (``--planner radiant``) or the even baseline, and writes ``plan.json`` plus
``plan.png`` (regions, Fig. 6/10) and ``convergence.png`` (Fig. 13) beside it.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from radiant._text import counted
from radiant.data.ground import estimate_up, to_ground

if TYPE_CHECKING:  # imported where they run: `radiant plan -h` loads neither
    from radiant.cli.figure_worker import FigureWorker

FloatArray = npt.NDArray[np.float64]


def _parse_up(text: str) -> FloatArray | None:
    if text == "auto":
        return None
    try:
        v = np.array([float(t) for t in text.split(",")], dtype=np.float64)
    except ValueError:
        raise ValueError(f"--up must be 'auto' or three numbers x,y,z (got {text!r})") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"--up must be a non-zero vector x,y,z (got {text!r})")
    return v / np.linalg.norm(v)


def read_colmap_centres(scene: Path) -> tuple[list[str], FloatArray]:
    """Image names and camera centres ``c = -R^T t`` (N, 3) of a COLMAP model.

    Looks for the model in ``scene/sparse/0``, ``scene/sparse`` or ``scene`` itself.
    Planning needs no pixels, so unlike ``radiant.data.load_scene`` this reads poses only and
    does not require the image files to be present.
    """
    from radiant.data.colmap import find_model_dir, read_reconstruction

    model_dir = find_model_dir(scene)
    if model_dir is None:
        raise ValueError(f"{scene}: no COLMAP model (sparse/0/cameras and images, .bin or .txt) found")
    rec = read_reconstruction(model_dir)  # checked: a bad line is named with its file
    names, centres = [], []
    for img in rec.images.values():
        if not img.has_pose:  # unregistered: no position to plan
            continue
        pose = img.cam_from_world
        pose = pose() if callable(pose) else pose
        rot = np.asarray(pose.rotation.matrix(), dtype=np.float64)
        t = np.asarray(pose.translation, dtype=np.float64)
        names.append(str(img.name))
        centres.append(-rot.T @ t)
    if not names:
        raise ValueError(f"{model_dir}: the COLMAP model has no images")
    order = np.argsort(names, kind="stable")
    return [names[i] for i in order], np.asarray(centres, dtype=np.float64)[order]


def read_positions_csv(path: Path) -> tuple[list[str], FloatArray]:
    """``name,x,y`` rows (an optional header row is skipped; extra columns, blank lines and
    ``#`` comment lines are allowed)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise ValueError(f"{path}:{line}: not UTF-8 text (byte {exc.object[exc.start]:#04x}); a positions "
                         "file is a UTF-8 CSV of name,x,y") from None
    plain = _parse_plain_csv(text)
    names, xy = plain if plain is not None else _parse_csv_rows(path, text)
    if not names:
        raise ValueError(f"{path}: no camera positions")
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: duplicate camera names")
    return names, xy


def _parse_plain_csv(text: str) -> tuple[list[str], FloatArray] | None:
    """The common case in one vectorised pass (~3x faster than row by row): no quotes, comments
    or blank lines, every row ``name,x,y[,...]`` with finite numbers, maybe a header. None for
    anything else, which :func:`_parse_csv_rows` then reads row by row and reports with its
    line number."""
    if '"' in text or "#" in text:
        return None
    lines = text.splitlines()
    first = lines[0].split(",") if lines else []
    if len(first) < 3:
        return None
    try:
        float(first[1]), float(first[2])
    except ValueError:
        lines = lines[1:]  # a header
    if not lines:
        return None
    try:
        xy = np.loadtxt(lines, delimiter=",", usecols=(1, 2), comments=None, ndmin=2, dtype=np.float64)
    except ValueError:
        return None
    names = [line.partition(",")[0].strip() for line in lines]
    if len(names) != xy.shape[0] or not np.all(np.isfinite(xy)):
        return None
    return names, xy


def _parse_csv_rows(path: Path, text: str) -> tuple[list[str], FloatArray]:
    names: list[str] = []
    xy: list[tuple[float, float]] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) < 3:
            raise ValueError(f"{path}:{lineno}: expected name,x,y (got {row!r})")
        try:
            x, y = float(row[1]), float(row[2])
        except ValueError:
            if not names and lineno == 1:
                continue  # header
            raise ValueError(f"{path}:{lineno}: x and y must be numbers (got {row[1:3]!r})") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"{path}:{lineno}: x and y must be finite")
        names.append(row[0].strip())
        xy.append((x, y))
    return names, np.asarray(xy, dtype=np.float64).reshape(-1, 2)


class SceneGround(NamedTuple):
    """The cameras a plan partitions: names, ground positions (N, 2), and how many test views of the
    scene were left out."""

    names: list[str]
    xy: FloatArray
    held_out: int = 0


def read_scene_ground(scene: str | Path, up: str = "0,0,1", *, training_only: bool = False) -> SceneGround:
    """Camera names and ground positions from a scene folder (COLMAP, transforms.json, Mega-NeRF) or a
    CSV file. ``training_only``: of a scene folder, only the views a ``radiant run`` trains (its test
    views left out, split as ``radiant.data.load_scene`` splits them)."""
    from radiant.data.load import detect_layout, test_split

    p = Path(scene)
    if p.is_file():
        return SceneGround(*read_positions_csv(p))
    if not p.is_dir():
        raise FileNotFoundError(f"scene {p} not found")
    if detect_layout(p) == "colmap":  # poses only: no image need be present
        names, centres = read_colmap_centres(p)
        test = test_split(p, names) if training_only else frozenset()
    else:
        from radiant.data import load_scene

        sc = load_scene(p)
        names, centres = [c.name for c in sc.cameras], np.stack([c.center for c in sc.cameras]).astype(np.float64)
        test = sc.test_names if training_only else frozenset()
    keep = np.array([n not in test for n in names], dtype=bool)
    if not keep.any():
        raise ValueError(f"{p}: every camera is a test view; --all-cameras plans them anyway")
    up_vec = _parse_up(up)
    if up_vec is None:
        up_vec = estimate_up(centres)
    return SceneGround([n for n, k in zip(names, keep, strict=True) if k], to_ground(centres[keep], up_vec),
                       int((~keep).sum()))


def calibrated_system(args: argparse.Namespace):  # -> radiant.plan.System
    """The system on the profile a ``radiant run`` with these options would plan with
    (``--calibrate``: measured on this host for the configuration, or its cached profile; the same
    cache entry, so the run that follows reuses it)."""
    from radiant.cli.run import run_config_from_args
    from radiant.runtime.executor import LocalExecutor

    if args.calibrate and args.profile is not None:
        raise ValueError("give --calibrate or --profile PATH, not both")
    if Path(args.scene).is_file():
        raise ValueError(f"--scene {args.scene}: --calibrate and --profile plan a run of a scene folder (its images "
                         f"and cameras set the configuration), not a CSV of positions")
    # radiant run's own configuration of these options: only planned here, so nothing of what the run
    # does after planning (faults, retries, image folders, progress) matters
    as_run = argparse.Namespace(**{**vars(args), "profile": "calibrate" if args.calibrate else args.profile,
                                   "address": None, "checkpoint_every": None, "retries": 2,
                                   "on_device_failure": "fail", "inject_fault": None, "images_root": None,
                                   "no_lpips": True, "no_progress": True})
    cfg = run_config_from_args(as_run, Path(args.out).parent)
    ex = LocalExecutor(cfg)  # prepares only: no role starts, the executor's kind sets the calibration's
    ex.scores_test_views = False  # only planned: a scene without test views is fine
    ex.prepare()
    print(f"cost profile: {ex.profile_choice.source} ({ex.profile_choice.path}), measured in "
          f"{ex.profile_choice.host_s:.1f} s")
    return ex.system


#: ``radiant plan``'s own options; the others are ``radiant run``'s, which set the configuration a
#: calibration measures.
PLAN_OPTIONS = frozenset({"scene", "system", "out", "planner", "seed", "up", "step", "threshold", "max_iterations",
                          "no_figures", "all_cameras", "calibrate", "profile", "func", "command"})


def unused_run_options(args: argparse.Namespace) -> list[str]:
    """The run options given without ``--calibrate`` or ``--profile``, where nothing reads them."""
    if args.calibrate or args.profile is not None:
        return []
    from radiant.cli import build_parser

    defaults = build_parser(["plan"]).parse_args(["plan", "--scene", "-", "--system", "-", "--out", "-"])
    return [f"--{k.replace('_', '-')}" for k, v in vars(args).items()
            if k not in PLAN_OPTIONS and v != getattr(defaults, k, v)]


def run(args: argparse.Namespace) -> int:
    from radiant.cli.figure_worker import FigureWorker

    unused = unused_run_options(args)
    if unused:
        raise ValueError(f"{', '.join(unused)}: the run's options set what --calibrate measures (or go with "
                         "--profile PATH); without either the plan is made on the system file's assumed costs "
                         "and would ignore them")
    if args.no_figures:
        return _plan(args, None)
    # matplotlib loads in a second process while this one plans (see figure_worker)
    with FigureWorker() as figures:
        return _plan(args, figures)


def _plan(args: argparse.Namespace, figures: FigureWorker | None) -> int:
    from radiant._atomic import check_output
    from radiant.plan import load_system, make_plan, write_json_atomic
    from radiant.plan.arp import PATIENCE
    from radiant.plan.system import resolve_system_path

    out = Path(args.out)
    if out.is_dir():  # (checked first: the figures go beside it, and would land one folder up)
        raise ValueError(f"--out {out}: is a folder; give the plan file to write, e.g. {out / 'plan.json'}")
    check_output(out, "--out")
    if args.threshold is not None and not args.threshold > 0:
        raise ValueError(f"--threshold {args.threshold}: ARP's threshold is a positive fraction of the mean time")
    if args.step is not None and not args.step > 0:
        raise ValueError(f"--step {args.step}: ARP's step is a positive distance")
    if args.max_iterations is not None and args.max_iterations < 0:
        raise ValueError(f"--max-iterations {args.max_iterations}: must be >= 0")
    if Path(args.scene).is_file():  # a CSV of ground positions has no test split and no up to read
        given = [o for o, on in (("--all-cameras", args.all_cameras), ("--up", args.up != "0,0,1")) if on]
        if given:
            raise ValueError(f"{' and '.join(given)}: {args.scene} is a CSV of ground positions, which has no "
                             "test views and no up; they apply to a scene folder")
    names, xy, held_out = read_scene_ground(args.scene, args.up, training_only=not args.all_cameras)
    if held_out:
        print(f"planning the scene's {len(names)} training views ({held_out} test views left out, as "
              f"radiant run does; --all-cameras plans them too)")
    system = load_system(resolve_system_path(args.system))
    if args.calibrate or args.profile is not None:
        system = calibrated_system(args)
    elif (unpriced := system.unpriced_note()) is not None:
        print(f"note: {unpriced} (--calibrate measures them)")
    plan = make_plan(xy, system, args.planner, seed=args.seed, step=args.step, threshold=args.threshold,
                     max_iterations=args.max_iterations)
    drawn: list[Path] = []
    if figures is not None:
        from radiant.plan.figures import plot_convergence, plot_plan  # no matplotlib until they draw

        threshold = system.arp.threshold if args.threshold is None else args.threshold
        drawn = [out.parent / "plan.png"]
        jobs: list = [(plot_plan, (plan, xy, drawn[0]))]
        if plan.planner == "radiant":  # the even baseline does not iterate: it has no convergence
            drawn.append(out.parent / "convergence.png")
            jobs.append((plot_convergence, (plan, drawn[1], threshold)))
        figures.draw(*jobs)
    for stale in (out.parent / "plan.png", out.parent / "convergence.png"):
        if stale not in drawn and stale.is_file():  # an earlier plan's, beside a plan it does not describe
            stale.unlink()
            print(f"removed {stale} (an earlier plan's figure; this one "
                  f"{'draws none' if figures is None else 'is the even planner, which does not iterate'})")
    doc = plan.to_json(names)
    # absolute, as radiant run records them: `radiant run --resume` reads them from another folder
    doc["scene"] = str(Path(args.scene).resolve())
    doc["system"] = str(resolve_system_path(args.system).resolve())
    doc["seed"] = args.seed
    write_json_atomic(out, doc)
    # the final figure leaves out the edges given no camera (their 0 s is no completion time)
    over = f" over the {counted(len(plan.edges) - len(plan.idle_edges), 'edge')} given cameras" if plan.idle_edges else ""
    if plan.planner == "radiant":
        cap = system.arp.max_iterations if args.max_iterations is None else args.max_iterations
        stop = ("converged" if plan.converged else "stopped at the cap" if plan.iterations >= cap
                else f"stopped: no better plan in {PATIENCE} moves")
        print(f"ARP: {counted(plan.iterations, 'iteration')}, imbalance {plan.imbalance[0]:.1%} -> "
              f"{plan.final_imbalance:.1%}{over} ({stop})")
    else:
        print(f"even: imbalance {plan.final_imbalance:.1%}{over}")
    for e in plan.edges:
        devs = ", ".join(f"{d.device} {len(d.cameras)}" for d in e.devices)
        print(f"  {e.edge}: {counted(len(e.cameras), 'camera')} ({devs}); predicted {e.times.total:.1f} s "
              f"(train {e.times.train:.1f}, aggregate {e.times.aggregate:.1f}, com {e.times.com:.1f})")
    print(f"predicted latency {plan.predicted_latency:.1f} s (cloud aggregation {plan.cloud_aggregate:.1f} s)")
    if figures is not None:
        figures.wait()
    print(f"wrote {out}" + "".join(f", {p}" for p in drawn))
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("plan", help="partition cameras over edges and devices (ARP + RTP)",
                              description=__doc__)
    p.add_argument("--scene", required=True, help="COLMAP scene directory, or a CSV of name,x,y ground positions")
    p.add_argument("--system", required=True,
                   help="system file (YAML), or the name of a shipped one: system1, system2")
    p.add_argument("--out", required=True, help="plan.json to write (figures go beside it)")
    p.add_argument("--planner", choices=("radiant", "even"), default="radiant")
    p.add_argument("--seed", type=int, default=0, help="seed of the camera-spacing sample (default 0)")
    p.add_argument("--up", default="0,0,1",
                   help="up direction x,y,z of a COLMAP scene, or 'auto' (plane fitted to the cameras)")
    p.add_argument("--step", type=float, default=None, help="fixed ARP step d (default: the system file's)")
    p.add_argument("--threshold", type=float, default=None, help="ARP threshold (default: the system file's)")
    p.add_argument("--max-iterations", type=int, default=None, help="ARP iteration cap (default: the system file's)")
    p.add_argument("--no-figures", action="store_true", help="do not write plan.png and convergence.png (ARP's only)")
    p.add_argument("--all-cameras", action="store_true",
                   help="of a scene folder, plan every camera, its test views too (default: the training views, "
                        "which radiant run plans)")
    g = p.add_argument_group("calibration", "plan on this host's measured costs for a run's configuration "
                             "(the options of radiant run, with its defaults; needs a scene with images)")
    g.add_argument("--calibrate", action="store_true",
                   help="measure (or reuse the cached) profile of this configuration on this host: the profile "
                        "radiant run with the same options plans with (and then reuses)")
    g.add_argument("--profile", default=None, metavar="PATH", help="plan on this profiles.json instead")
    from radiant.cli.run import (
        add_epoch_options,
        add_executor_option,
        add_fusion_options,
        add_job_options,
        add_profile_options,
    )

    add_executor_option(g, help="the run's executor, whose device jobs the calibration measures: ray (one thread "
                                "per device by default, as many counts at once as devices share this host) or "
                                "local (all cores, one count after another) (default ray, as radiant run)")
    add_job_options(g)
    add_epoch_options(g)
    add_fusion_options(g)
    add_profile_options(g)
    p.set_defaults(func=run)
