"""The fusion ablation inside ``radiant experiment paper`` (Table III, Figs. 11–12), on the radiant
run of each system: aggregate (the run itself and the epoch sweep) against the two merges —
by the regions' camera-position boundaries (``merge-camera``) and by what the cameras see
(``merge-footprint``). Standalone, the same comparison is ``radiant experiment fusion``
(``experiments.fusion``). Writes ``fusion.json``, ``fusion.md``, ``fig11_SYSTEM.png`` and
``fig12_SYSTEM.png``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from radiant._text import counted
from radiant.experiments.quality import centralized
from radiant.experiments.scale import ExperimentSettings
from radiant.experiments.system_runs import MissingStrategy, SystemRuns
from radiant.runtime.report import fmt, plot_crops
from radiant.runtime.store import write_json, write_text

Log = Callable[[str], None]
KEYS = ("psnr", "ssim", "lpips", "boundary_psnr", "boundary_views", "gaussians")


def plot_sweep(sweep: Sequence[dict], merges: dict[str, dict], central_psnr: float | None, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from radiant.figures import save_figure

    fig, ax = plt.subplots(figsize=(5.8, 3.6))
    x = [s["epochs"] for s in sweep]
    ax.plot(x, [s["psnr"] for s in sweep], "o-", color="C0", label="aggregate, all test views")
    ax.plot(x, [s["boundary_psnr"] for s in sweep], "s-", color="C1", label="aggregate, boundary views")
    ys = [v for s in sweep for v in (s["psnr"], s["boundary_psnr"]) if v is not None]
    for i, (name, m) in enumerate(merges.items()):
        if m.get("boundary_psnr") is not None:
            ax.axhline(m["boundary_psnr"], color=f"C{i + 2}", ls=":", label=f"{name}, boundary")
            ys.append(m["boundary_psnr"])
    if central_psnr is not None:
        ax.axhline(central_psnr, color="k", ls="--", lw=1, label="centralized, all")
        ys.append(central_psnr)
    ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
    ax.set_xlabel("aggregation epochs (edges and cloud)")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    save_figure(fig, path)
    plt.close(fig)


def crops(runs: SystemRuns, rows: dict[str, dict], path: Path) -> dict:
    """Fig. 12: ground truth and every fusion at the boundary view with the median gain of aggregate
    over the fairer merge (the footprint one where it ran), a typical view rather than the best."""
    from radiant.gaussians.ply import load_ply
    from radiant.train import render_views

    base = "merge-footprint" if "merge-footprint" in rows else "merge-camera"
    agg = {v["name"]: v["psnr"] for v in rows["radiant"]["views"]}
    bnd = [(agg[v["name"]] - v["psnr"], v["name"]) for v in rows[base]["views"] if v["boundary"]]
    if not bnd:
        return {"view": None, "reason": "no boundary views"}
    gain, name = sorted(bnd)[len(bnd) // 2]
    ev = runs.executor("radiant", trained=False).evaluator()
    i = [c.name for c in ev.cameras].index(name)
    panels = [("ground truth", np.asarray(ev.images[i]))]
    for method, r in rows.items():
        img = render_views(load_ply(r["model"]), [ev.cameras[i]], background=ev.background, backend=ev.backend)[0]
        psnr = next(v["psnr"] for v in r["views"] if v["name"] == name)
        panels.append((f"{'aggregate' if method == 'radiant' else method}: {psnr:.2f} dB", img.numpy()))
    plot_crops(panels, path, f"{runs.name}, boundary view {name} (median gain over {base} on {len(bnd)} boundary "
                             f"views: {gain:+.2f} dB)")
    return {"view": name, "gain_db": gain, "against": base, "boundary_views": len(bnd)}


def run_fusion_sweep(settings: ExperimentSettings, log: Log, runs: dict[str, SystemRuns] | None = None) -> dict:
    runs = runs or {s: SystemRuns(settings, s, log) for s in settings.systems}
    central = centralized(settings, log)
    out = Path(settings.out)
    doc: dict = {"systems": {}, "missing": []}
    md = ["# Fusion (Table III, Figs. 11–12)", "", "Aggregate at edges and cloud against merge by the regions' camera "
          "boundaries and merge by the cameras' footprints, on the same device models of each system's radiant run.",
          "", "| system | fusion | PSNR ↑ | SSIM ↑ | LPIPS ↓ | boundary PSNR ↑ | Gaussians |", "|---|---|---|---|---|---|---|"]
    for r in runs.values():
        rows: dict[str, dict] = {"merge-camera": r.merge_camera()}
        try:
            rows["merge-footprint"] = r.merge_footprint()
        except MissingStrategy as exc:
            log(f"{r.name} merge-footprint: NOT RUN: {exc}")
            doc["missing"].append({"method": "merge-footprint", "system": r.name, "reason": str(exc)})
        rows["radiant"] = r.hierarchy("radiant")
        sweep = [{"epochs": e, **{k: s[k] for k in KEYS}} for e in settings.scale.fusion_epochs
                 for s in [r.aggregate_epochs(e)]]
        scored = r.score("centralized", Path(central["model"]), central["model_key"])
        merges = {k: v for k, v in rows.items() if k != "radiant"}
        plot_sweep(sweep, merges, scored["psnr"], out / f"fig11_{r.name}.png", f"{r.name}: quality against epochs")
        crop = crops(r, rows, out / f"fig12_{r.name}.png")
        gains = {f"aggregate_minus_{k}_boundary_psnr": (None if v["boundary_psnr"] is None else
                                                         rows["radiant"]["boundary_psnr"] - v["boundary_psnr"])
                 for k, v in merges.items()}
        doc["systems"][r.name] = {"fusions": {k: {m: v[m] for m in KEYS} for k, v in rows.items()}, "epochs": sweep,
                                  "crops": crop, "gains": gains, "figures": [f"fig11_{r.name}.png", f"fig12_{r.name}.png"]}
        for k, v in rows.items():
            label = f"aggregate ({counted(settings.scale.epochs, 'epoch')})" if k == "radiant" else k
            md.append(f"| {r.name} | {label} | {fmt(v['psnr'])} | {fmt(v['ssim'], 3)} | {fmt(v['lpips'], 3)} | "
                      f"{fmt(v['boundary_psnr'])} | {v['gaussians']} |")
    md.append("")
    for name, s in doc["systems"].items():
        md += [f"{name}: " + ", ".join(f"{k.replace('_', ' ')} {fmt(v)} dB" for k, v in s["gains"].items()), "",
               f"![fig11 {name}](fig11_{name}.png)", "", f"![fig12 {name}](fig12_{name}.png)", ""]
    for m in doc["missing"]:
        md.append(f"- **{m['method']} on {m['system']} did not run**: {m['reason']}")
    write_json(out / "fusion.json", doc)
    write_text(out / "fusion.md", "\n".join(md))
    return doc
