"""The ``radiant`` command: one entry point, one module per subcommand.

:data:`SUBCOMMANDS` names each subcommand with its one-line help and the module that builds
its parser. That module defines ``add_parser(subparsers)``, which adds the sub-parser and
sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code)
as its default. A module is imported only when its subcommand runs (or prints its own help):
several of them import torch, which alone takes seconds, and ``radiant --help`` or
``radiant plan`` need none of it.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Subcommand:
    """A subcommand as ``radiant --help`` lists it, before its module is loaded."""

    help: str
    """The one-line help; the module's ``add_parser`` passes the same text (a test checks it)."""
    module: str
    """The module whose ``add_parser(subparsers)`` adds the full sub-parser."""


SUBCOMMANDS: dict[str, Subcommand] = {
    "demo": Subcommand("the embedded default: synthetic scene, plan, hierarchy, evaluation, report",
                       "radiant.cli.demo"),
    "scene": Subcommand("make scenes (synthetic aerial scene, or from a folder of photos)", "radiant.cli.scene"),
    "plan": Subcommand("partition cameras over edges and devices (ARP + RTP)", "radiant.cli.plan"),
    "profile": Subcommand("measure/fit device cost functions, or derive a scaled class", "radiant.cli.profile"),
    "train": Subcommand("train one 3DGS model on a scene's images", "radiant.cli.train"),
    "run": Subcommand("run the whole hierarchy (Ray actors, or --executor local in this process)", "radiant.cli.run"),
    "eval": Subcommand("image metrics of a model on a scene's views", "radiant.cli.eval"),
    "render": Subcommand("render a model at a scene's cameras (PNG per view)", "radiant.cli.render"),
    "cluster": Subcommand("Ray cluster for a system: the ray start line of each machine; which roles have a node",
                          "radiant.cli.cluster"),
    "extend": Subcommand("add a newly surveyed area to a finished run: new edges, seam-only cloud fusion",
                         "radiant.cli.extend"),
    "experiment": Subcommand("the paper's experiments (fusion, quality, latency, convergence, paper)", "radiant.cli.experiment"),
    "view": Subcommand("look at a model or a run in the browser (viser)", "radiant.cli.view"),
}


class CLIError(Exception):
    """A user-facing error: printed without a traceback, exit code 2."""


def option_named(message: str, args: argparse.Namespace, *, prefixes: Sequence[str] = ("",),
                 renamed: dict[str, str] | None = None) -> str:
    """``message`` of a configuration's own check, whose first word after one of ``prefixes`` names
    its parameter (``steps_per_image must be >= 1``), with that word written as the command's option
    (``--steps-per-image must be >= 1``) where ``args`` has it (``renamed``: parameter -> option
    destination where they differ); any other message as it is."""
    for prefix in prefixes:
        if message.startswith(prefix):
            field, sep, rest = message[len(prefix):].partition(" ")
            dest = (renamed or {}).get(field, field)
            if sep and rest.startswith("must ") and field.isidentifier() and hasattr(args, dest):
                return f"--{dest.replace('_', '-')} {rest}"
    return message


def build_parser(load: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand; the full sub-parsers of ``load`` (default: all of them).

    Subcommands not in ``load`` get a bare sub-parser carrying only their help line, which
    is all ``radiant --help`` shows of them.
    """
    full = set(SUBCOMMANDS) if load is None else set(load)
    unknown = full - set(SUBCOMMANDS)
    if unknown:
        raise KeyError(f"no such subcommand(s): {sorted(unknown)}")
    parser = argparse.ArgumentParser(
        prog="radiant",
        description="Hierarchical cloud-edge-device 3D Gaussian Splatting for large scenes.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, spec in SUBCOMMANDS.items():
        if name in full:
            importlib.import_module(spec.module).add_parser(sub)
        else:
            sub.add_parser(name, help=spec.help)
    return parser


def command_of(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` runs: its first word that is not an option (the top-level parser
    takes no option but ``-h``), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = command_of(argv)
    # An unknown word loads nothing: argparse then names the valid choices.
    parser = build_parser([command] if command in SUBCOMMANDS else [])
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 1
    from radiant.errors import RunFailure, Terminated

    terminate_as_interrupt()
    keep_interrupts_from_finalisers()
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # (stdout closed by the reader, e.g. `| head`): not the user's error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush stays quiet
        return 141
    except (CLIError, ValueError, OSError, RunFailure) as exc:
        # OSError: a path that is a folder, a file where a folder must go, no permission, ...
        if os.environ.get(DEBUG_ENV):
            raise
        print(f"radiant {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # (a native wait that the handler's exception interrupts may raise a plain KeyboardInterrupt
        # in its place: Ray's ray.get does; so the handler's record decides)
        terminated = isinstance(exc, Terminated) or _sigterm_received.is_set()
        how = "SIGTERM" if terminated else "Ctrl-C"
        print(f"radiant {args.command}: interrupted ({how}){interrupted_hint(args)}", file=sys.stderr)
        return 143 if terminated else 130


#: Set (to anything) to get the traceback of an error the command would print as one line.
DEBUG_ENV = "RADIANT_DEBUG"

#: What an interrupted subcommand leaves, where it can be continued.
INTERRUPTED_HINT = {
    "run": "; the finished work is kept in the run folder: the same command again continues it",
    "extend": "; the finished work is kept in the output folder: the same command again continues it",
    "experiment": "; finished runs are kept: the same command again reuses them",
    "demo": "; the same command again reuses the finished devices",
}


def interrupted_hint(args: argparse.Namespace) -> str:
    """What an interrupted command leaves (:data:`INTERRUPTED_HINT`); for a run or an extension only
    once its folder exists (a Ctrl-C during the calibration comes before it: nothing is kept)."""
    if args.command in ("run", "extend"):
        folder = getattr(args, "out", None) or getattr(args, "resume", None)
        if folder is None or not Path(folder).is_dir():
            return "; nothing was written yet"
    if args.command == "train":
        from radiant.cli.train import interrupted_train_hint

        return interrupted_train_hint(args)
    return INTERRUPTED_HINT.get(args.command, "")


def keep_interrupts_from_finalisers() -> None:
    """An interrupt raised inside a finaliser is not lost (``radiant.errors.keep_lost_interrupt``): no
    "Exception ignored in ... KeyboardInterrupt" traceback, and the training loop stops at its next
    step. Other unraisable exceptions go to the hook that was there before."""
    from radiant.errors import keep_lost_interrupt

    previous = sys.unraisablehook
    if getattr(previous, "_radiant", False):
        return

    def hook(unraisable: sys.UnraisableHookArgs) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            keep_lost_interrupt(unraisable.exc_value)
            return
        previous(unraisable)

    hook._radiant = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


#: Set by the SIGTERM handler of :func:`terminate_as_interrupt`.
_sigterm_received = threading.Event()


def terminate_as_interrupt() -> None:
    """SIGTERM (what ``timeout``, schedulers and systemd send) ends a command as Ctrl-C does.

    pycolmap installs glog's failure-signal handler when it is imported, which turns SIGTERM into a
    native stack dump and leaves no chance to clean up; importing it first and installing ours after
    keeps ours. A native call that is running when the signal arrives finishes first (as with Ctrl-C)."""
    from radiant.errors import Terminated

    try:
        import pycolmap  # noqa: F401  (see above: its handler must be installed before ours)
    except ImportError:  # pragma: no cover - pycolmap is a dependency
        pass

    def interrupt(signum: int, frame: object) -> None:
        _sigterm_received.set()
        raise Terminated()

    if threading.current_thread() is threading.main_thread():  # (signal.signal is main-thread only)
        signal.signal(signal.SIGTERM, interrupt)


if __name__ == "__main__":
    sys.exit(main())
