"""``radiant experiment convergence`` (paper Fig. 13): ARP's imbalance ``max_m |T^m − T̄| / T̄`` at
every iteration, one line per system, from each system's radiant plan (plan.json). Writes
``convergence.json``, ``convergence.md`` and ``fig13_convergence.png``."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from radiant.experiments.scale import ExperimentSettings
from radiant.experiments.system_runs import SystemRuns
from radiant.runtime.store import write_json, write_text

Log = Callable[[str], None]


def plot_convergence(series: dict[str, list[float]], threshold: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from radiant.figures import save_figure

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, (system, vals) in enumerate(series.items()):
        ys = [v if math.isfinite(v) else float("nan") for v in vals]
        ax.plot(range(len(ys)), ys, marker=".", color=f"C{i}", label=system)
        if system in threshold:
            ax.axhline(threshold[system], color=f"C{i}", ls="--", lw=0.8)
    ax.set_xlabel("ARP iteration")
    ax.set_ylabel(r"max$_m|T^m-\bar T|/\bar T$ (predicted)")
    ax.set_title("ARP convergence (dashed: each system's threshold)")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)
    plt.close(fig)


def run_convergence(settings: ExperimentSettings, log: Log, runs: dict[str, SystemRuns] | None = None) -> dict:
    """Plans every system with ARP (the radiant run's plan; kept plans are read back)."""
    from radiant.plan import load_system

    runs = runs or {s: SystemRuns(settings, s, log) for s in settings.systems}
    series: dict[str, list[float]] = {}
    thresholds: dict[str, float] = {}
    for r in runs.values():
        row = r.hierarchy("radiant")
        series[r.name] = [float("nan") if v is None else float(v) for v in row["imbalance"]]
        thresholds[r.name] = float(load_system(r.system_path).arp.threshold)
    out = Path(settings.out)
    plot_convergence(series, thresholds, out / "fig13_convergence.png")
    doc = {"imbalance": series, "threshold": thresholds,
           "iterations": {k: len(v) - 1 for k, v in series.items()},
           "final": {k: (v[-1] if v else None) for k, v in series.items()},
           # which runs' plans these are: a folder shared by the quick and the default scale keeps both
           "settings": {"scene": str(settings.scene), "scale": settings.scale.as_dict()}}
    write_json(out / "convergence.json", doc)
    md = ["# ARP convergence (Fig. 13)", "", f"Scene `{settings.scene}`, scale `{settings.scale.name}`: the plans of "
          "its radiant runs.", "", "| system | iterations | first imbalance | final imbalance | threshold |",
          "|---|---|---|---|---|"]
    for k, v in series.items():
        md.append(f"| {k} | {len(v) - 1} | {v[0]:.3f} | {v[-1]:.3f} | {thresholds[k]:g} |" if v else f"| {k} | 0 | — | — | |")
    md += ["", "![convergence](fig13_convergence.png)", ""]
    write_text(out / "convergence.md", "\n".join(md))
    return doc
