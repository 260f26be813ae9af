"""``radiant experiment latency`` (paper Fig. 9, Fig. 10): end-to-end latency per method and system,
predicted and emulated side by side, Radiant against even and against the Fed3DGS-style
baseline; a Gantt chart of one run (devices, transfers, edges, cloud on one time axis, like
Fig. 3); the ARP partition of each system with each region's latency.

Emulated: the modelled hardware (runtime.clock); predicted: the plan's cost model, calibrated on
this host; host: measured here, each node as if it had the machine to itself. Writes
``latency.json``, ``latency.md``, ``fig9_latency.png``, ``gantt_SYSTEM.png`` and
``fig10_partition_SYSTEM.png``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from radiant.experiments.quality import SYSTEM_METHODS, centralized
from radiant.experiments.scale import ExperimentSettings
from radiant.experiments.system_runs import SystemRuns
from radiant.runtime.report import fmt
from radiant.runtime.store import write_json, write_text

Log = Callable[[str], None]
FIG9_METHODS = ("even", "radiant", "fed3dgs")


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or not b > 0 else float(a) / float(b)


def comparisons(rows: Sequence[dict]) -> list[dict]:
    """Per system: Radiant's latency as a fraction of even's and of the Fed3DGS-style baseline's."""
    out = []
    for system in dict.fromkeys(r["system"] for r in rows if r["system"] is not None):
        by = {r["method"]: r for r in rows if r["system"] == system}
        item: dict[str, Any] = {"system": system}

        def value(method: str, fig: str, by: dict = by) -> float | None:
            return by[method][fig] if method in by else None

        for fig in ("emulated_s", "predicted_s"):
            item[f"radiant_over_even_{fig}"] = ratio(value("radiant", fig), value("even", fig))
            item[f"radiant_over_fed3dgs_{fig}"] = ratio(value("radiant", fig), value("fed3dgs", fig))
        out.append(item)
    return out


def plot_fig9(rows: Sequence[dict], path: Path) -> None:
    """Grouped bars: per system, even / radiant / fed3dgs, emulated solid and predicted hatched."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from radiant.figures import save_figure

    systems = list(dict.fromkeys(r["system"] for r in rows if r["system"] is not None))
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    w = 0.13
    for j, system in enumerate(systems):
        by = {r["method"]: r for r in rows if r["system"] == system}
        for i, m in enumerate(FIG9_METHODS):
            r = by.get(m)
            if r is None:
                continue
            x = j + (i - 1) * 2.2 * w
            ax.bar(x - w / 2, r["emulated_s"] or np.nan, w, color=f"C{i}", label=f"{m} emulated" if j == 0 else None)
            ax.bar(x + w / 2, r["predicted_s"] or np.nan, w, color=f"C{i}", alpha=0.45, hatch="//",
                   label=f"{m} predicted" if j == 0 else None)
    ax.set_xticks(range(len(systems)), systems)
    ax.set_ylabel("end-to-end latency (s)")
    ax.set_title("end-to-end latency (emulated solid, predicted hatched)")
    ax.legend(fontsize=7, ncol=3)
    save_figure(fig, path)
    plt.close(fig)


def gantt_bars(latency: dict) -> list[tuple[str, float, float, str]]:
    """(lane, start, duration, stage) on the emulated time axis, from a latency.json of the hierarchy
    (devices, transfers, edges, cloud) or of the Fed3DGS-style run (devices, then the cloud's updates)."""
    bars: list[tuple[str, float, float, str]] = []

    def node(lane: str, start: float, stages: dict) -> float:
        t = start
        for name, st in stages.items():
            bars.append((lane, t, float(st["emulated_s"]), name))
            t += float(st["emulated_s"])
        return t

    if "updates" in latency:  # the Fed3DGS-style document
        for name, d in latency["devices"].items():
            node(name, 0.0, {"init": {"emulated_s": d["init_emulated_s"]}, "train": {"emulated_s": d["train_emulated_s"]},
                             "upload": {"emulated_s": d["upload_emulated_s"]}})
        for u in latency["updates"]:
            if "start_emulated_s" in u:
                bars.append(("cloud", u["start_emulated_s"], u["end_emulated_s"] - u["start_emulated_s"], "aggregate"))
        return bars
    done: dict[str, float] = {}
    for name, d in latency["devices"].items():
        done[name] = node(name, 0.0, d["stages"])
    edge_done: dict[str, float] = {}
    for name, e in latency["edges"].items():
        kids = [done[n] for n, d in latency["devices"].items() if d["parent"] == name]
        edge_done[name] = node(name, max(kids, default=0.0), e["stages"])
    node("cloud", max(edge_done.values(), default=0.0), latency["cloud"]["stages"])
    return bars


def plot_gantt(panels: Sequence[tuple[str, dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from radiant.figures import save_figure

    colours = {"init": "C0", "train": "C1", "upload": "C2", "aggregate": "C3"}
    heights = [len({b[0] for b in gantt_bars(lat)}) for _, lat in panels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 0.32 * sum(heights) + 1.4 * len(panels)), squeeze=False,
                             gridspec_kw={"height_ratios": heights}, constrained_layout=True)
    for ax, (title, lat) in zip(axes[:, 0], panels, strict=True):
        bars = gantt_bars(lat)
        lanes = list(dict.fromkeys(b[0] for b in bars))
        for lane, start, dur, stage in bars:
            ax.barh(lanes.index(lane), dur, left=start, color=colours.get(stage, "C7"), edgecolor="black", linewidth=0.3)
        ax.set_yticks(range(len(lanes)), lanes, fontsize=7)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("emulated time (s)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    axes[0, 0].legend(handles, list(colours), fontsize=7, loc="upper right")
    save_figure(fig, path)
    plt.close(fig)


def table_lines(rows: Sequence[dict], comps: Sequence[dict]) -> list[str]:
    L = ["| system | method | predicted s | emulated s | host s |", "|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['system'] or '—'} | {r['method']} | {fmt(r['predicted_s'], 1)} | {fmt(r['emulated_s'], 1)} | "
                 f"{fmt(r.get('host_s'), 1)} |")
    L += ["", "| system | radiant / even (emulated) | radiant / even (predicted) | radiant / fed3dgs (emulated) | "
          "radiant / fed3dgs (predicted) |", "|---|---|---|---|---|"]
    for c in comps:
        L.append(f"| {c['system']} | {fmt(c['radiant_over_even_emulated_s'], 3)} | {fmt(c['radiant_over_even_predicted_s'], 3)} | "
                 f"{fmt(c['radiant_over_fed3dgs_emulated_s'], 3)} | {fmt(c['radiant_over_fed3dgs_predicted_s'], 3)} |")
    return L


def write_latency(out: Path, rows: Sequence[dict], missing: Sequence[dict], settings: ExperimentSettings) -> dict:
    comps = comparisons(rows)
    plot_fig9(rows, out / "fig9_latency.png")
    figures: dict[str, list[str]] = {"gantt": [], "partition": []}
    for system in dict.fromkeys(r["system"] for r in rows if r["system"] is not None):
        by = {r["method"]: r for r in rows if r["system"] == system}
        panels = [(f"{system} {m}", json.loads(Path(by[m]["latency_file"]).read_text()))
                  for m in ("radiant", "fed3dgs") if m in by]
        if panels:
            plot_gantt(panels, out / f"gantt_{system}.png")
            figures["gantt"].append(f"gantt_{system}.png")
        if "radiant" in by and Path(by["radiant"]["plan_figure"]).is_file():
            shutil.copyfile(by["radiant"]["plan_figure"], out / f"fig10_partition_{system}.png")
            figures["partition"].append(f"fig10_partition_{system}.png")
    regions = {r["system"]: r["regions"] for r in rows if r["method"] == "radiant"}
    table_rows = [{k: r.get(k) for k in ("method", "system", "predicted_s", "emulated_s", "host_s")} for r in rows]
    doc = {"rows": table_rows,
           "comparisons": comps, "regions": regions, "missing": list(missing), "figures": figures,
           "settings": {"scene": str(settings.scene), "scale": settings.scale.as_dict()}}
    write_json(out / "latency.json", doc)
    md = ["# Latency (Fig. 9, Fig. 10)", "", f"Scene `{settings.scene}`, scale `{settings.scale.name}`.", "",
          "Emulated: the modelled hardware; predicted: the plan's calibrated cost "
          "model; host: measured on this machine, each node as if alone on it.", "", *table_lines(table_rows, comps), "",
          "![fig9](fig9_latency.png)", "", *[f"![gantt]({g})" for g in figures["gantt"]],
          *[f"![partition]({p})" for p in figures["partition"]], ""]
    write_text(out / "latency.md", "\n".join(md))
    return doc


def latency_rows(runs: dict[str, SystemRuns], central: dict, log: Log) -> tuple[list[dict], list[dict]]:
    rows: list[dict] = [{"method": "centralized", "system": None, "predicted_s": None,
                         "emulated_s": central["emulated_s"], "host_s": central["host_s"]}]
    missing: list[dict] = []
    for r in runs.values():
        got, miss = r.methods(SYSTEM_METHODS)
        rows += got
        missing += miss
    return rows, missing


def run_latency(settings: ExperimentSettings, log: Log, runs: dict[str, SystemRuns] | None = None) -> dict:
    runs = runs or {s: SystemRuns(settings, s, log) for s in settings.systems}
    rows, missing = latency_rows(runs, centralized(settings, log), log)
    return write_latency(Path(settings.out), rows, missing, settings)
