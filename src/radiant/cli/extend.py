"""``radiant extend``: add a newly surveyed area to a finished run (issue 14, ``radiant.runtime.extend``)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "add a newly surveyed area to a finished run: new edges, seam-only cloud fusion"


def extend_main(args: argparse.Namespace) -> int:
    from radiant.cli.run import run_config_from_args
    from radiant.runtime.extend import ExtensionPipeline
    from radiant.runtime.inputs import check_run_folder

    run_dir = Path(args.run)
    out = Path(args.out)
    if out.resolve() == run_dir.resolve():
        raise ValueError(f"--out {out}: must be a new folder, not the base run --run {run_dir}")
    if run_dir.resolve() in out.resolve().parents:  # (the base run's folder holds only its own work)
        raise ValueError(f"--out {out}: is inside the base run --run {run_dir}: give a folder outside it")
    check_run_folder(out)
    cfg = run_config_from_args(args, out)
    ExtensionPipeline(cfg, run_dir).run()
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from radiant.cli.run import _doc, add_epoch_options, add_profile_options, add_run_options

    p = subparsers.add_parser(
        "extend", help=HELP,
        description="From a finished run RUNDIR (plan.json, global.ply) and a scene holding its cameras plus new "
                    "ones, plan the new training cameras over the system's new edges (edges not in the old plan) "
                    "with ARP + RTP, train the new devices, aggregate at the new edges, and at the cloud fuse the "
                    "new edge models with the old global model retraining only near the seam. Writes NEWRUN/"
                    "{plan.json, latency.json, metrics.json, global.ply, report.md}. Roles run in this process.")
    p.add_argument("--run", required=True, metavar="RUNDIR", help="the finished run to extend")
    p.add_argument("--scene", required=True, help="the extended scene (the run's cameras plus new ones)")
    p.add_argument("--system", required=True, help="system file: the old edges (may stay, unused) plus new ones")
    p.add_argument("--out", required=True, metavar="NEWRUN", help="the new run folder")
    add_epoch_options(p)
    p.add_argument("--profile", default="calibrate", metavar="calibrate|assumed|PATH",
                   help=_doc("profile", "calibrate"))
    add_profile_options(p)
    add_run_options(p)
    p.set_defaults(func=extend_main, executor="local", address=None, checkpoint_every=None, retries=2,
                   on_device_failure="fail", inject_fault=None, images_root=None, edge_fusion="aggregate",
                   cloud_fusion=None)
