"""``radiant experiment paper``: every experiment of the paper on one scene, in one folder.

Runs (each method once, kept for reruns: ``experiments.kept``) the centralized baseline and, per
system, the radiant, even, Fed3DGS-style and merge runs; then writes the outputs of
``experiment quality``, ``latency``, ``convergence`` and the fusion ablation, and

- ``report.json`` — exactly ``{"quality": [...], "latency": [...]}`` as issue 13 specifies (for
  scripts); everything else is in ``paper.json``;
- ``report.html`` — every table and figure (images beside it, no network), what each shows, the
  commands that reproduce it and the machine it ran on (``experiments.report_html``).
"""

from __future__ import annotations

import os
import platform
import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from radiant.experiments.convergence import run_convergence
from radiant.experiments.fusion_sweep import run_fusion_sweep
from radiant.experiments.latency import run_latency
from radiant.experiments.quality import report_rows, run_quality
from radiant.experiments.scalability import run_for_paper as run_scalability_for_paper
from radiant.experiments.scale import ExperimentSettings
from radiant.experiments.system_runs import SystemRuns
from radiant.runtime.store import write_json

Log = Callable[[str], None]
LATENCY_KEYS = ("method", "system", "predicted_s", "emulated_s")
QUALITY_KEYS = ("method", "system", "psnr", "ssim", "lpips", "boundary_psnr", "privacy", "scalability")


def machine() -> dict[str, Any]:
    """What ran it: host, CPU, cores, load, versions (the report's "machine" section)."""
    import torch

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"host": platform.node(), "cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "loadavg": list(os.getloadavg()), "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def report_json(quality: dict, latency: dict) -> dict:
    """``report.json``: the two lists, with exactly the keys of issue 13."""
    return {"quality": [{k: r[k] for k in QUALITY_KEYS} for r in report_rows(quality["rows"])],
            "latency": [{k: r.get(k) for k in LATENCY_KEYS} for r in latency["rows"]]}


def check_report(doc: dict) -> list[str]:
    """What is wrong with a ``report.json`` document (empty when it follows the schema)."""
    from radiant.experiments.columns import METHODS

    errs: list[str] = []
    if set(doc) != {"quality", "latency"}:
        errs.append(f"top-level keys {sorted(doc)} (expected quality, latency)")
    for part, keys in (("quality", QUALITY_KEYS), ("latency", LATENCY_KEYS)):
        rows = doc.get(part)
        if not isinstance(rows, list) or not rows:
            errs.append(f"{part}: not a non-empty list")
            continue
        for i, r in enumerate(rows):
            if not isinstance(r, dict) or set(r) != set(keys):
                errs.append(f"{part}[{i}]: keys {sorted(r) if isinstance(r, dict) else r!r}, expected {sorted(keys)}")
                continue
            if r["method"] not in METHODS:
                errs.append(f"{part}[{i}]: unknown method {r['method']!r}")
            if (r["system"] is None) != (r["method"] == "centralized"):
                errs.append(f"{part}[{i}]: system must be null exactly for centralized")
            if part == "quality" and not (isinstance(r["privacy"], bool) and isinstance(r["scalability"], bool)):
                errs.append(f"quality[{i}]: privacy and scalability must be booleans")
    return errs


def reproduce_commands(settings: ExperimentSettings, argv: Sequence[str] | None) -> list[str]:
    """The command as given, then each experiment's over the same folder: every option that enters
    the kept runs' keys where it is not its default (seed, profile, backend, LPIPS) and the threads,
    so that they reuse the runs, not retrain them otherwise; ``--jobs`` on ``paper`` only (the others
    have none)."""
    q = shlex.quote
    common = f"--scene {q(str(settings.scene))} --out {q(str(settings.out))}"
    common += f" --systems {q(','.join(settings.systems))}" + (" --quick" if settings.scale.name == "quick" else "")
    if settings.seed != 0:
        common += f" --seed {settings.seed}"
    if settings.profile != "calibrate":
        common += f" --profile {q(settings.profile)}"
    if settings.backend != "auto":
        common += f" --backend {q(settings.backend)}"
    if not settings.with_lpips:
        common += " --no-lpips"
    if settings.num_threads is not None:
        common += f" --threads {settings.num_threads}"
    jobs = f" --jobs {settings.jobs}" if settings.jobs > 1 else ""
    cmds = [] if not argv else ["radiant " + " ".join(q(a) for a in argv)]
    cmds += [f"radiant experiment paper {common}{jobs}"]
    cmds += [f"radiant experiment {e} {common}" for e in ("quality", "latency", "convergence")]
    return list(dict.fromkeys(cmds))


def merged_stages(final: dict[str, dict[str, str]], lanes: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    """The report's pass's stages with the lanes' over them: a run a lane computed is ``ran`` (the
    pass found it kept and said ``reused``)."""
    out = {system: dict(d) for system, d in final.items()}
    for system, d in lanes.items():
        for method, how in d.items():
            if how == "ran" or method not in out.setdefault(system, {}):
                out[system][method] = how
    return out


def run_paper(settings: ExperimentSettings, log: Log, argv: Sequence[str] | None = None) -> dict:
    from radiant.experiments.lanes import lane_settings, train_in_lanes
    from radiant.experiments.report_html import write_report_html

    t0, cpu0 = time.perf_counter(), time.process_time()
    start = machine()
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    given = settings  # (the commands to reproduce it are the user's options, not the lanes' threads)
    settings = lane_settings(settings)
    lanes, lane_stages = train_in_lanes(settings, log) if settings.jobs > 1 else ({}, {})
    runs = {s: SystemRuns(settings, s, log) for s in settings.systems}
    steps = [("scalability (Table II's scalability column)", run_scalability_for_paper), ("quality (Table II)", run_quality), ("latency (Figs. 9-10)", run_latency),
             ("convergence (Fig. 13)", run_convergence), ("fusion (Table III, Figs. 11-12)", run_fusion_sweep)]
    docs: dict[str, dict] = {}
    for i, (label, fn) in enumerate(steps, 1):
        log(f"paper [{i}/{len(steps)}]: {label}, {time.perf_counter() - t0:.0f} s so far")
        docs[label.split()[0]] = fn(settings, log, runs)
    report = report_json(docs["quality"], docs["latency"])
    errs = check_report(report)
    if errs:
        raise RuntimeError("report.json does not follow its schema: " + "; ".join(errs))
    write_json(out / "report.json", report)
    end = machine()
    paper = {"settings": {"scene": str(settings.scene), "systems": list(settings.systems), "seed": settings.seed,
                          "scale": settings.scale.as_dict(), "threads": settings.num_threads, "jobs": settings.jobs},
             "lanes_s": lanes,
             "machine": {**start, "loadavg_end": end["loadavg"]}, "commands": reproduce_commands(given, argv),
             "wall_s": time.perf_counter() - t0,
             # this process and its lanes' (all threads); the lanes' alone are in lanes_s
             "process_cpu_s": time.process_time() - cpu0 + sum(t["cpu_s"] for t in lanes.values()),
             # what this invocation computed, in its lanes or in the report's pass (which then finds
             # the lanes' runs kept), and what it read back from an earlier one
             "stages": merged_stages({name: dict(r.stages) for name, r in runs.items()}, lane_stages),
             "missing": docs["quality"]["missing"], **docs}
    write_json(out / "paper.json", paper)
    write_report_html(out, paper)
    in_lanes = f" in {len(lanes)} processes" if lanes else ""
    log(f"paper: {paper['wall_s']:.0f} s wall ({paper['process_cpu_s']:.0f} s CPU{in_lanes}); wrote {out / 'report.html'}")
    return paper


