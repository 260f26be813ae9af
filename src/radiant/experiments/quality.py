"""``radiant experiment quality`` (paper Table II): PSNR, SSIM, LPIPS overall and on boundary views,
per method and system, with the privacy and scalability columns derived from what ran, and the
paper's own Table II rows beside ours, marked as the paper's (Mill-19, not our scene).

Writes ``quality.json``, ``quality.md`` and ``fig_quality.png`` in the experiment folder.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from radiant.experiments.baselines.centralized import centralized_config, train_centralized
from radiant.experiments.columns import privacy_of, scalability_evidence, scalability_of
from radiant.experiments.kept import keep, load_kept, stage_key
from radiant.experiments.scale import ExperimentSettings
from radiant.experiments.system_runs import SystemRuns
from radiant.runtime.report import fmt
from radiant.runtime.store import write_json, write_text

Log = Callable[[str], None]

#: The paper's Table II (Mill-19 Rubble / Building at 1152×864 on GPUs): shown beside ours, never as
#: ours. Privacy and scalability as the paper's text states them (§IV-C).
PAPER_TABLE_II: tuple[dict[str, Any], ...] = (
    {"method": "3DGS (centralized)", "rubble": (25.51, 0.725, 0.316), "building": (22.53, 0.738, 0.214),
     "scalability": False, "privacy": False},
    {"method": "Fed3DGS", "rubble": (20.62, 0.588, 0.437), "building": (18.66, 0.602, 0.362),
     "scalability": True, "privacy": False},
    {"method": "Even-system1", "rubble": (23.93, 0.719, 0.324), "building": (21.19, 0.682, 0.304),
     "scalability": True, "privacy": True},
    {"method": "Even-system2", "rubble": (24.08, 0.729, 0.310), "building": (21.33, 0.698, 0.297),
     "scalability": True, "privacy": True},
    {"method": "Radiant-system1", "rubble": (24.44, 0.737, 0.305), "building": (21.57, 0.716, 0.292),
     "scalability": True, "privacy": True},
    {"method": "Radiant-system2", "rubble": (24.53, 0.740, 0.284), "building": (21.66, 0.723, 0.236),
     "scalability": True, "privacy": True},
)

#: In the order they run: radiant first (its run scores every model of the system), even before
#: fed3dgs (which fuses the even run's devices).
SYSTEM_METHODS = ("radiant", "even", "fed3dgs", "merge-camera", "merge-footprint")


def centralized(settings: ExperimentSettings, log: Log) -> dict:
    """The centralized baseline's run (kept in ``OUT/runs/centralized``)."""
    s = settings.scale
    d = Path(settings.out) / "runs" / "centralized"
    key = stage_key(method="centralized", **settings.identity())
    kept = load_kept(d, key)
    if kept is not None:
        log(f"centralized: reusing the finished run in {d}")
        return kept
    from radiant.data import load_scene
    from radiant.data.images import ImageLoader
    from radiant.gaussians.ply import save_ply

    scene = load_scene(settings.scene)
    loader = ImageLoader(scene, s.downscale)
    bg = tuple(float(x) for x in scene.background)
    from radiant.train.config import DEVICE_DENSIFICATION

    # the devices' densification (the hierarchy's trainer settings), so only the schedule differs
    cfg = centralized_config(s.centralized_steps, s.centralized_schedule, seed=settings.seed, background=bg,  # type: ignore[arg-type]
                             backend=settings.backend, num_threads=settings.num_threads,
                             overrides=dict(DEVICE_DENSIFICATION))
    log(f"centralized: {len(scene.train_cameras)} training images on one node, {s.centralized_steps} steps "
        f"({s.centralized_schedule} schedule), --init sparse")
    run = train_centralized(loader, [c.name for c in scene.train_cameras], scene.points, scene.point_colors, cfg,
                            progress=settings.progress)
    d.mkdir(parents=True, exist_ok=True)
    save_ply(run.model, d / "global.ply")
    audit = run.transport.audit().as_dict()
    write_json(d / "transport.json", {"privacy": audit, "messages": run.transport.summary()[:5],
                                      "bytes": run.transport.bytes_sent()})
    scal, why = scalability_of("centralized")
    emulated = min(run.info["cpu_s"] / max(cfg.num_threads or _threads(), 1), run.info["host_s"])
    return keep(d, key, {"method": "centralized", "system": None, **run.info, "emulated_s": emulated,
                         "predicted_s": None, "model": str(d / "global.ply"), "model_key": key,
                         "privacy": privacy_of(audit), "privacy_violations": len(audit["violations"]),
                         "privacy_example": (audit["violations"] or [None])[0],
                         "scalability": scal, "scalability_reason": why})


def _threads() -> int:
    import torch

    return int(torch.get_num_threads())


def system_rows(runs: SystemRuns, central: dict, log: Log) -> tuple[list[dict], list[dict]]:
    """Every method's row on one system (the centralized model scored on its views), and the
    baselines that could not run, with why."""
    rows: list[dict] = []
    scored = runs.score("centralized", Path(central["model"]), central["model_key"])
    rows.append({**{k: v for k, v in central.items() if k not in ("system",)}, **scored, "method": "centralized",
                 "system": runs.name})
    got, missing = runs.methods(SYSTEM_METHODS)
    return rows + got, missing


def report_rows(rows: Sequence[dict]) -> list[dict]:
    """``report.json``'s ``quality`` list: one centralized row (system null, scored on the first
    system's views), then every method of every system."""
    out: list[dict] = []
    seen_central = False
    for r in rows:
        if r["method"] == "centralized":
            if seen_central:
                continue
            seen_central = True
            system = None
        else:
            system = r["system"]
        out.append({"method": r["method"], "system": system, "psnr": r["psnr"], "ssim": r["ssim"],
                    "lpips": r["lpips"], "boundary_psnr": r["boundary_psnr"], "privacy": bool(r["privacy"]),
                    "scalability": bool(r["scalability"])})
    return out


def yes_no(flag: bool) -> str:
    return "yes" if flag else "no"


def table_lines(rows: Sequence[dict]) -> list[str]:
    L = ["| system | method | PSNR ↑ | SSIM ↑ | LPIPS ↓ | boundary PSNR ↑ | Gaussians | scalability | privacy |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['system']} | {r['method']} | {fmt(r['psnr'])} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} | "
                 f"{fmt(r['boundary_psnr'])} ({r['boundary_views']} views) | {r['gaussians']} | "
                 f"{yes_no(r['scalability'])} | {yes_no(r['privacy'])} |")
    return L


def paper_lines() -> list[str]:
    L = ["| method (the paper's Table II, Mill-19) | Rubble PSNR / SSIM / LPIPS | Building PSNR / SSIM / LPIPS | "
         "scalability | privacy |", "|---|---|---|---|---|"]
    for r in PAPER_TABLE_II:
        L.append(f"| {r['method']} (paper) | {' / '.join(str(x) for x in r['rubble'])} | "
                 f"{' / '.join(str(x) for x in r['building'])} | {yes_no(r['scalability'])} | {yes_no(r['privacy'])} |")
    return L


def gaps(rows: Sequence[dict]) -> list[dict]:
    """Per system: radiant against centralized and Fed3DGS-style (PSNR), aggregate against both merges (boundary)."""
    out = []
    for system in dict.fromkeys(r["system"] for r in rows):
        by = {r["method"]: r for r in rows if r["system"] == system}

        def diff(a: str, b: str, key: str = "psnr", by: dict = by) -> float | None:
            if a in by and b in by and by[a][key] is not None and by[b][key] is not None:
                return float(by[a][key] - by[b][key])
            return None

        out.append({"system": system, "centralized_minus_radiant_psnr": diff("centralized", "radiant"),
                    "radiant_minus_fed3dgs_psnr": diff("radiant", "fed3dgs"),
                    "radiant_minus_merge_camera_boundary_psnr": diff("radiant", "merge-camera", "boundary_psnr"),
                    "radiant_minus_merge_footprint_boundary_psnr": diff("radiant", "merge-footprint", "boundary_psnr")})
    return out


def plot_quality(rows: Sequence[dict], path: Path) -> None:
    """PSNR overall and on boundary views, per method, one group per system."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from radiant.figures import save_figure

    systems = list(dict.fromkeys(r["system"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(systems), figsize=(5.2 * len(systems), 3.6), squeeze=False)
    for ax, system in zip(axes[0], systems, strict=True):
        by = {r["method"]: r for r in rows if r["system"] == system}
        x = np.arange(len(methods))
        allp = [by[m]["psnr"] if m in by and by[m]["psnr"] is not None else np.nan for m in methods]
        bnd = [by[m]["boundary_psnr"] if m in by and by[m]["boundary_psnr"] is not None else np.nan for m in methods]
        ax.bar(x - 0.2, allp, 0.4, label="all test views")
        ax.bar(x + 0.2, bnd, 0.4, label="boundary views")
        ax.set_xticks(x, methods, rotation=30, ha="right", fontsize=8)
        vals = [v for v in allp + bnd if np.isfinite(v)]
        if vals:
            ax.set_ylim(min(vals) - 2.0, max(vals) + 1.0)
        ax.set_ylabel("PSNR (dB)")
        ax.set_title(system)
        ax.legend(fontsize=7)
    save_figure(fig, path)
    plt.close(fig)


def write_quality(out: Path, rows: Sequence[dict], missing: Sequence[dict], settings: ExperimentSettings) -> dict:
    # the scalability column from what the folder shows now (a kept row may predate the experiment)
    evidence = scalability_evidence(out)
    def column(method: str) -> dict[str, Any]:
        scal, why = scalability_of("radiant" if method.startswith("aggregate-") else method, evidence)
        return {"scalability": scal, "scalability_reason": why}

    rows = [{**r, **column(r["method"])} for r in rows]
    doc = {"rows": list(rows), "missing": list(missing), "gaps": gaps(rows), "paper_table_ii": list(PAPER_TABLE_II),
           "settings": {"scene": str(settings.scene), "scale": settings.scale.as_dict()}}
    write_json(out / "quality.json", doc)
    plot_quality(rows, out / "fig_quality.png")
    md = ["# Quality (Table II)", "", f"Scene `{settings.scene}`, scale `{settings.scale.name}`. Boundary views are "
          "those of each system's radiant plan; the centralized model is scored on each system's views.", "",
          *table_lines(rows), ""]
    for m in missing:
        md.append(f"- **{m['method']} on {m['system']} did not run**: {m['reason']}")
    md += ["", "The paper's own figures (Mill-19 on GPUs; not our scene, not our runs):", "", *paper_lines(), "",
           "![quality](fig_quality.png)", ""]
    write_text(out / "quality.md", "\n".join(md))
    return doc


def run_quality(settings: ExperimentSettings, log: Log, runs: dict[str, SystemRuns] | None = None) -> dict:
    out = Path(settings.out)
    runs = runs or {s: SystemRuns(settings, s, log) for s in settings.systems}
    central = centralized(settings, log)
    rows: list[dict] = []
    missing: list[dict] = []
    for r in runs.values():
        got, miss = system_rows(r, central, log)
        rows += got
        missing += miss
    return write_quality(out, rows, missing, settings)
