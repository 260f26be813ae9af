"""``radiant cluster commands|check``: the ``ray start`` line of every machine of a system, and
which roles a running cluster can host."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from radiant._text import counted

HELP = "Ray cluster for a system: the ray start line of each machine; which roles have a node"


def commands_main(args: argparse.Namespace) -> int:
    from radiant.plan.system import load_system, resolve_system_path
    from radiant.runtime.cluster import head_address, start_commands

    system = load_system(resolve_system_path(args.system))
    lines = start_commands(system, args.head_ip, args.port, args.device_cpus)
    if args.json:
        print(json.dumps([{"machine": m, "command": c} for m, c in lines], indent=2))
        return 0
    print(f"# Ray cluster for {system.source}: run each line on its machine (the head first).")
    print("# Token authentication: on the head, `ray get-auth-token --generate`; copy ~/.ray/auth_token to")
    print("# every other machine (or export RAY_AUTH_TOKEN there) before its `ray start`.")
    for machine, cmd in lines:
        print(f"\n# {machine}\n{cmd}")
    # the path as the head reads it, wherever the line is pasted (a shipped system's name as given)
    named = args.system if not Path(args.system).exists() else str(Path(args.system).resolve())
    print(f"\n# then, on the head:\nradiant run --scene SCENE --system {named} --out RUNDIR "
          f"--address {head_address(args.head_ip, args.port)}")
    return 0


def check_main(args: argparse.Namespace) -> int:
    import ray

    from radiant.plan.system import load_system, resolve_system_path
    from radiant.runtime.cluster import node_cpus, placements, probe_head, too_few_cpus

    if args.threads < 1:
        print(f"radiant cluster: error: --threads must be at least 1 (got {args.threads})", file=sys.stderr)
        return 2
    system = load_system(resolve_system_path(args.system))
    probe_head(args.address)
    ray.init(address=args.address, include_dashboard=False, log_to_driver=False)
    try:
        nodes = ray.nodes()
    finally:
        ray.shutdown()
    rows = placements(system, nodes)
    cpus = node_cpus(nodes)
    missing = [p for p in rows if not p.nodes]
    # a device actor reserves its training threads' CPUs: on a node with fewer it waits forever
    short = too_few_cpus(rows, nodes, {p.role: args.threads for p in rows if p.tier == "device"})
    if args.json:
        print(json.dumps([{"role": p.role, "tier": p.tier, "resource": p.resource, "nodes": list(p.nodes),
                           "cpus": [cpus.get(n, 0.0) for n in p.nodes]} for p in rows], indent=2))
    else:
        for p in rows:
            where = ", ".join(f"{n[:12]} ({cpus.get(n, 0.0):g} CPU)" for n in p.nodes) if p.nodes else "NO NODE"
            print(f"{p.tier:6s} {p.role:24s} {p.resource:36s} {where}")
        print(f"{len(rows) - len(missing)} of {len(rows)} roles have a node"
              + (f"; missing: {', '.join(p.role for p in missing)}" if missing else ""))
    status = 0
    if missing:
        print(f"radiant cluster: error: no node offers the resource of {counted(len(missing), 'role')}; "
              "start them with the lines of `radiant cluster commands`", file=sys.stderr)
        status = 1
    if short:
        print(f"radiant cluster: error: {counted(len(short), 'device')} would wait forever for the CPUs of "
              f"--threads {args.threads}: " + "; ".join(short)
              + "; start those nodes with more --num-cpus, or run with a smaller --threads", file=sys.stderr)
        status = 1
    return status


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("cluster", help=HELP, description=HELP + ". See docs/cluster.md.")
    sub = p.add_subparsers(dest="cluster_command", required=True, metavar="{commands,check}")
    c = sub.add_parser("commands", help="print the ray start line of every machine")
    c.add_argument("--system", required=True, help="SYSTEM.yaml, or system1 / system2")
    c.add_argument("--head-ip", default="HEAD_IP", help="the cloud machine's address as the others reach it")
    c.add_argument("--port", type=int, default=6379, help="the head's port (default 6379)")
    c.add_argument("--device-cpus", type=int, default=1, help="CPUs a device machine offers (default 1)")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    c.set_defaults(func=commands_main)
    k = sub.add_parser("check", help="which roles of a system a running cluster can host")
    k.add_argument("--system", required=True, help="SYSTEM.yaml, or system1 / system2")
    k.add_argument("--address", required=True, help="the cluster's address (HEAD_IP:PORT)")
    k.add_argument("--threads", type=int, default=1,
                   help="the threads each device will train with, as `radiant run --threads` (default 1, the "
                        "run's under Ray): a device whose nodes offer fewer CPUs is an error")
    k.add_argument("--json", action="store_true", help="machine-readable output")
    k.set_defaults(func=check_main)
