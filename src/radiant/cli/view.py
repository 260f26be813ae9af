"""``radiant view``: look at a model, or a whole run, in the browser.

``radiant view MODEL.ply`` shows the Gaussians; ``radiant view RUNDIR`` adds the cameras as
frustums coloured by region (shaded by device), the regions on the ground and a switch between
the global model and each edge's. The page is served on loopback unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import ipaddress
import signal
import sys
import time
from pathlib import Path

from radiant.cli import CLIError


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    from radiant.view import ViewerError, check_port, load_view_content, start_viewer

    def log(msg: str) -> None:
        print(f"[radiant view] {msg}", file=sys.stderr, flush=True)

    try:
        check_port(args.host, args.port)  # before the models load (start_viewer checks again, at once)
        if not is_loopback(args.host):  # (after the check: a host that is no address is refused, not warned of)
            log(f"warning: serving on {args.host}, not loopback: anyone who can reach this machine on port "
                f"{args.port} can see the model and the camera poses")
        content = load_view_content(args.target, args.scene)
        for note in content.notes:
            log(note)
        if args.model is not None and args.model not in content.models:
            if len(content.models) == 1:  # a PLY, or a run without edge models
                raise ViewerError(f"--model {args.model}: {args.target} holds one model, not a run's edge models")
            raise ViewerError(f"--model {args.model}: {args.target} has the models {', '.join(content.models)}")
        viewer = start_viewer(content, host=args.host, port=args.port, log=log, model=args.model)
    except ViewerError as exc:
        raise CLIError(str(exc)) from None
    # `kill` (SIGTERM) stops the viewer as Ctrl-C does; a job started in the background of a
    # script ignores SIGINT, so this is how such a viewer is ended.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    log(f"{len(content.cameras)} cameras, {len(content.regions)} regions, models: {', '.join(content.models)}")
    print(f"open {viewer.url} in a browser (Ctrl-C or kill stops the viewer)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        viewer.stop()
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("view", help="look at a model or a run in the browser (viser)", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", type=Path, metavar="MODEL.ply|RUNDIR", help="a 3DGS .ply, or a folder radiant run wrote")
    p.add_argument("--scene", type=Path, default=None,
                   help="scene whose cameras to draw (default: the one the run records, or RUNDIR/scene)")
    p.add_argument("--model", default=None, metavar="LABEL",
                   help="model shown first: global (default) or an edge's name (RUNDIR/edge_models/EDGE.ply)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080; 0 = any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1, this machine only; 0.0.0.0 = every interface)")
    p.set_defaults(func=run)
