"""``radiant profile``: measure and fit device cost functions, or derive a scaled class.

* ``radiant profile --scene DIR --out profiles.json [--counts 8,16,32] [--steps-scaler S]``
  trains and initialises device models on k images of the scene for each k on this host,
  fits train/init time, model bytes and edge aggregation time with non-negative
  polynomials, and writes the class (fit, measured points and fit error) to the file.
* ``radiant profile --derive NAME --speed S --from profiles.json --out profiles.json``
  adds class NAME: the host class (or ``--base``) on hardware S times as fast.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path
from typing import Any

from radiant.cli import CLIError
from radiant.cli._lists import integers


def _read_doc(path: Path) -> dict[str, Any]:
    from radiant.plan.profiles import read_profiles_document

    try:
        doc = read_profiles_document(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"profiles file {path} not found") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("classes"), dict):
        raise ValueError(f"{path}: not a profiles file (no 'classes' mapping)")
    return doc


def _check_class_name(option: str, name: str) -> None:
    if not name.strip():
        raise ValueError(f"{option} must name the class (got {name!r})")


def run_derive(args: argparse.Namespace) -> int:
    from radiant._atomic import check_output, write_json_atomic
    from radiant.plan import derive_entry
    from radiant.plan.profiles import parse_profiles

    if args.speed is None:
        raise ValueError("--derive needs --speed")
    _check_class_name("--derive", args.derive)
    if args.scene is not None:
        raise ValueError("--derive scales a class of --from (or --out); it measures nothing: drop --scene")
    check_output(args.out, "--out")
    out = Path(args.out)
    src = Path(args.from_ or args.out)
    doc = _read_doc(src)
    parse_profiles(doc, str(src))  # validate before deriving
    base = str(args.base or doc.get("host"))
    if base not in doc["classes"]:
        raise ValueError(f"{src}: no class {base!r} to derive from (classes: {sorted(doc['classes'])})")
    if args.derive in (base, doc.get("host")):
        raise ValueError(f"--derive {args.derive}: would replace the class it is derived from or the measured "
                         f"host class of {src} (and lose its measurements); give the new class another name")
    entry = derive_entry(doc["classes"][base], base, args.speed, args.max_images)
    if out.exists() and out.resolve() != src.resolve():
        # the class goes into the profiles file already there (updated in place), never over another file
        doc = _read_doc(out)
        parse_profiles(doc, str(out))
    doc["classes"][args.derive] = entry
    parse_profiles(doc, str(args.out))
    write_json_atomic(args.out, doc)
    print(f"{args.out}: class {args.derive} = {base} at speed {args.speed:g} "
          f"(times / {args.speed:g}, bytes unchanged)")
    return 0


def run_measure(args: argparse.Namespace) -> int:
    from radiant._atomic import write_json_atomic
    from radiant.plan import fit_profile

    try:
        from radiant.experiments.profiling import AGGREGATE_EPOCHS, measure_points
    except ModuleNotFoundError as exc:
        if exc.name in ("radiant.experiments", "radiant.experiments.profiling"):
            raise CLIError("measuring needs radiant.experiments.profiling (the device trainer), which is "
                           "not available in this installation; derive classes with --derive instead") from None
        raise
    from radiant._atomic import check_output

    counts = integers("--counts", args.counts, minimum=1)
    _check_class_name("--name", args.name)
    if not args.steps_scaler > 0:
        raise ValueError(f"--steps-scaler must be positive, got {args.steps_scaler}")
    check_output(args.out, "--out")
    if Path(args.out).exists():
        _read_doc(Path(args.out))  # the class is added to this file: refuse one that is not a profiles file now
    points = measure_points(Path(args.scene), counts, args.steps_scaler, epochs=AGGREGATE_EPOCHS)
    entry = fit_profile(points, max_images=args.max_images)
    out = Path(args.out)
    doc: dict[str, Any] = _read_doc(out) if out.exists() else {"classes": {}}
    doc["host"] = args.name
    doc["machine"] = platform.platform()
    doc["scene"] = str(args.scene)
    doc["steps_scaler"] = args.steps_scaler
    # what the aggregation was timed at: without it a run was priced as if measured at its own edge
    # epochs (the edges' price never moved with them, and the cloud's moved against them)
    doc["aggregate_epochs"] = float(AGGREGATE_EPOCHS)
    doc["classes"][args.name] = entry
    write_json_atomic(out, doc)
    for key, err in entry["fit_error"].items():
        print(f"{key}: coefficients {entry[key]}, RMSE {err['rmse']:.4g}, relative {err['relative']:.2%}")
    print(f"wrote class {args.name} to {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.max_images is not None and args.max_images < 1:  # (a class no command would read)
        raise ValueError(f"--max-images must be a positive image count, got {args.max_images}")
    if args.derive is not None:
        return run_derive(args)
    if args.scene is None:
        raise ValueError("give --scene DIR to measure, or --derive NAME --speed S to derive a class")
    return run_measure(args)


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("profile", help="measure/fit device cost functions, or derive a scaled class",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="profiles.json to write (updated in place if it exists)")
    p.add_argument("--scene", help="scene directory to measure on (COLMAP layout)")
    p.add_argument("--counts", default="8,16,32", help="image counts k to measure (default 8,16,32)")
    p.add_argument("--steps-scaler", type=float, default=1.0, help="scale of the trainer's step schedule")
    p.add_argument("--name", default="host", help="class name of the measured profile (default host)")
    p.add_argument("--max-images", type=int, default=None, help="memory cap of the class (Eqn. 20)")
    p.add_argument("--derive", metavar="NAME", help="add class NAME scaled from the host class")
    p.add_argument("--speed", type=float, help="relative speed of the derived class (e.g. 0.35)")
    p.add_argument("--from", dest="from_", metavar="PROFILES", help="profiles file to derive from (default --out)")
    p.add_argument("--base", help="class to derive from (default: the file's host class)")
    p.set_defaults(func=run)
