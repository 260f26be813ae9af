"""The fusion experiment (paper §IV-E, Table III, Figs. 11 and 12): merge against aggregate.

One ARP plan, every device trained once; then the global model is built by

(a) ``merge``      — edges cut device models to their RTP strips, the cloud cuts edge models to
                     the ARP regions, each concatenating the crops (by camera positions);
(a') ``merge_footprint`` — the strategy ``merge-footprint`` (issue 17): each Gaussian kept by the
                     part whose cameras' ground footprints are nearest it; absent strategy: not
                     run, and ``missing`` says why;
(b) ``aggregate``  — edges and cloud concatenate and retrain on synthetic views for E epochs
                     (E = the default, 10, or the largest count asked for if 10 is not);
(c) ``epochs``     — (b) for every count in the sweep (0 = plain concatenation);
(d) ``centralized``— one model from all training images (SfM on all of them, the same training
                     schedule, i.e. as many steps as the busiest device).

Writes fusion.json, fusion.md (Table III style), fig11_epochs.png and fig12_boundary.png. Each
variant's ``seconds`` is its host time on this machine: the fusion (every edge, then the cloud,
run one after another here; the synthetic views of each edge are rendered once and their
rendering time is counted in every variant that uses them) or, for the centralized baseline, init
plus training.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from radiant._text import counted
from radiant.aggregate.strategy import FusionMode
from radiant.experiments.system_runs import FOOTPRINT_MERGE, MissingStrategy, require_fusion_mode
from radiant.figures import save_figure
from radiant.runtime.executor import FusionOutcome, LocalExecutor, Pipeline, RunConfig, print_log
from radiant.runtime.report import fmt, plot_crops
from radiant.runtime.store import write_json, write_text

DEFAULT_EPOCHS = (0, 1, 2, 5, 10)


def figures(metrics: dict, gaussians: int, seconds: float, **extra: Any) -> dict:
    return {"psnr": metrics["overall"]["psnr"], "ssim": metrics["overall"]["ssim"], "lpips": metrics["overall"]["lpips"],
            "boundary_psnr": metrics["boundary"]["psnr"], "boundary_ssim": metrics["boundary"]["ssim"],
            "interior_psnr": metrics["interior"]["psnr"], "gaussians": int(gaussians), "seconds": float(seconds),
            **extra}


def _log_figures(log, label: str, f: dict) -> None:
    log(f"{label}: PSNR {fmt(f['psnr'])} dB (boundary {fmt(f['boundary_psnr'])} dB), SSIM {fmt(f['ssim'], 3)}, "
        f"{f['gaussians']} Gaussians, {fmt(f['seconds'], 1)} s")


def fusion_seconds(outcome: FusionOutcome) -> float:
    return float(sum(e.aggregate_s for e in outcome.edge_results.values()) + outcome.cloud.aggregate_s)


def train_centralized(ex: Pipeline) -> tuple[Any, float, dict]:
    """A single model from every training image (the privacy-violating upper reference)."""
    from radiant.train import train_from_images

    cams = [ex.loader.camera(n) for n in ex.train_names]
    images = [ex.loader.load(n) for n in ex.train_names]
    s = ex.settings
    job = train_from_images(cams, images, s.train_config(), init="sfm", sfm_options=s.sfm_options(),
                            progress=ex.cfg.progress)
    ex.log(f"centralized: {job.n_points} initial points ({job.init_method}) from {len(cams)} images in "
           f"{job.init_s:.1f} s")
    if job.message:
        ex.log(f"centralized: {job.message}")
    return job.model, job.init_s + job.train_s, {"init_s": job.init_s, "train_s": job.train_s, "steps": job.steps,
                                                 "init_method": job.init_method}


def boundary_crops(ex: Pipeline, models: dict[str, Any], metrics: dict[str, dict], path: Path) -> dict:
    """Fig. 12: ground truth, merge and aggregate at one boundary test view.

    The view shown is the boundary view with the *median* aggregate-minus-merge PSNR gain (a
    typical view, not the best case); the caption says which."""
    from radiant.train import render_views

    ev = ex.evaluator()
    bviews = {v["name"]: v for v in metrics["merge"]["views"] if v["boundary"]}
    if not bviews:
        return {"view": None, "reason": "no boundary views"}
    agg = {v["name"]: v for v in metrics["aggregate"]["views"]}
    gains = sorted((agg[n]["psnr"] - v["psnr"], n) for n, v in bviews.items())
    gain, name = gains[len(gains) // 2]
    i = [c.name for c in ev.cameras].index(name)
    cam, gt = ev.cameras[i], ev.images[i]
    panels = [("ground truth", np.asarray(gt))]
    for label in [k for k in ("merge", "merge_footprint", "aggregate") if k in models]:
        img = render_views(models[label], [cam], background=ev.background, backend=ex.cfg.backend)[0].numpy()
        panels.append((f"{label}: {next(v['psnr'] for v in metrics[label]['views'] if v['name'] == name):.2f} dB", img))
    plot_crops(panels, path, f"boundary view {name} (median gain over {len(gains)} boundary views: {gain:+.2f} dB)")
    return {"view": name, "gain_db": gain, "boundary_views": len(gains)}


def plot_epochs(result: dict, path: Path) -> None:
    """Fig. 11: PSNR overall and on boundary views against aggregation epochs, merge and
    centralized as reference lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = result["epochs"]
    x = [e["epochs"] for e in ep]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(x, [e["psnr"] for e in ep], "o-", label="aggregate, all test views")
    ax.plot(x, [e["boundary_psnr"] for e in ep], "s-", label="aggregate, boundary views")
    m = result["merge"]
    ax.axhline(m["psnr"], color="C0", ls=":", label="merge, all")
    if m["boundary_psnr"] is not None:
        ax.axhline(m["boundary_psnr"], color="C1", ls=":", label="merge, boundary")
    c = result.get("centralized")
    if c:
        ax.axhline(c["psnr"], color="k", ls="--", lw=1, label="centralized, all")
    # reference lines do not take part in autoscaling: make room for all of them
    ys = [v for e in ep for v in (e["psnr"], e["boundary_psnr"]) if v is not None]
    ys += [v for v in (m["psnr"], m["boundary_psnr"], c["psnr"] if c else None) if v is not None]
    ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
    ax.set_xlabel("aggregation epochs (edge and cloud)")
    ax.set_ylabel("PSNR (dB)")
    ax.legend(fontsize=7)
    ax.set_title("quality against aggregation epochs")
    save_figure(fig, path)
    plt.close(fig)


def table_lines(result: dict) -> list[str]:
    L = ["| method | PSNR ↑ | SSIM ↑ | LPIPS ↓ | boundary PSNR ↑ | Gaussians | seconds (host) |",
         "|---|---|---|---|---|---|---|"]
    for key, label in (("merge", "Merge (camera boundaries)"), ("merge_footprint", "Merge (footprints)"), ("aggregate", f"Aggregate ({counted(result['aggregate']['epochs'], 'epoch')})"),
                       ("centralized", "Centralized 3DGS")):
        r = result.get(key)
        if r is None:
            continue
        L.append(f"| {label} | {fmt(r['psnr'])} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} | "
                 f"{fmt(r['boundary_psnr'])} | {r['gaussians']} | {fmt(r['seconds'], 1)} |")
    L += ["", "| aggregation epochs | PSNR | SSIM | LPIPS | boundary PSNR | Gaussians | seconds |",
          "|---|---|---|---|---|---|---|"]
    for r in result["epochs"]:
        L.append(f"| {r['epochs']} | {fmt(r['psnr'])} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} | "
                 f"{fmt(r['boundary_psnr'])} | {r['gaussians']} | {fmt(r['seconds'], 1)} |")
    return L


def run_fusion(config: RunConfig, epochs: Sequence[int] = DEFAULT_EPOCHS, *, centralized: bool = True,
               log=print_log) -> dict:
    """Run the fusion experiment; writes its files under ``config.out`` and returns fusion.json."""
    t_all, cpu_all = time.perf_counter(), time.process_time()
    eps = sorted({int(e) for e in epochs})
    if not eps or eps[0] < 0:
        raise ValueError(f"fusion: epoch counts must be >= 0, got {list(epochs)}")
    main_e = 10 if 10 in eps else eps[-1]
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    ex = LocalExecutor(config, log)
    ex.setup()
    ex.plan()
    ex.write_plan(out)
    t0 = time.perf_counter()
    ex.train_devices()
    devices_s = time.perf_counter() - t0
    metrics: dict[str, dict] = {}
    models: dict[str, Any] = {}
    audits: dict[str, dict] = {}

    log("fusion (a): merge at edges and cloud")
    o = ex.fuse("merge", "merge", 0, 0).whole("fusion (a): merge")
    metrics["merge"] = ex.evaluate(o.model)
    models["merge"] = o.model
    audits["merge"] = o.transport.audit().as_dict()
    result: dict[str, Any] = {"merge": figures(metrics["merge"], len(o.model), fusion_seconds(o)), "missing": []}
    _log_figures(log, "merge", result["merge"])
    try:
        require_fusion_mode(FOOTPRINT_MERGE)
    except MissingStrategy as exc:
        log(f"fusion (a'): merge-footprint NOT RUN: {exc}")
        result["merge_footprint"] = None
        result["missing"].append({"method": FOOTPRINT_MERGE, "reason": str(exc)})
    else:
        log("fusion (a'): merge by the cameras' footprints at edges and cloud")
        mode = cast(FusionMode, FOOTPRINT_MERGE)
        o = ex.fuse(mode, mode, 0, 0).whole("fusion (a'): merge-footprint")
        metrics["merge_footprint"] = ex.evaluate(o.model)
        models["merge_footprint"] = o.model
        audits["merge_footprint"] = o.transport.audit().as_dict()
        result["merge_footprint"] = figures(metrics["merge_footprint"], len(o.model), fusion_seconds(o))
        _log_figures(log, "merge-footprint", result["merge_footprint"])
    sweep = []
    for e in eps:
        log(f"fusion (b/c): aggregate at edges and cloud, {e} epochs")
        o = ex.fuse("aggregate", "aggregate", e, e).whole(f"fusion (b/c): aggregate, {e} epochs")
        m = ex.evaluate(o.model)
        fig = figures(m, len(o.model), fusion_seconds(o), epochs=e,
                      edge_render_s=sum(r.render_s for r in o.edge_results.values()),
                      edge_retrain_s=sum(r.retrain_s for r in o.edge_results.values()),
                      cloud_s=o.cloud.aggregate_s)
        sweep.append(fig)
        _log_figures(log, f"aggregate ({counted(e, 'epoch')})", fig)
        audits[f"aggregate_{e}"] = o.transport.audit().as_dict()
        if e == main_e:
            metrics["aggregate"] = m
            models["aggregate"] = o.model
            result["aggregate"] = dict(fig)
            latency = ex.latency(o)
            write_json(out / "latency.json", latency)
    result["epochs"] = sweep
    if centralized:
        log("fusion (d): centralized baseline on all training images")
        cm, secs, info = train_centralized(ex)
        metrics["centralized"] = ex.evaluate(cm)
        result["centralized"] = figures(metrics["centralized"], len(cm), secs, **info)
        _log_figures(log, "centralized", result["centralized"])
    else:
        result["centralized"] = None
    result["crops"] = boundary_crops(ex, models, metrics, out / "fig12_boundary.png")
    plot_epochs(result, out / "fig11_epochs.png")
    tc = ex.settings.train_config()
    result["settings"] = {
        "scene": str(config.scene), "system": str(config.system), "planner": config.planner,
        "device_steps": tc.schedule().total, "steps_scaler": tc.steps_scaler, "iters": tc.iters,
        "downscale": config.downscale, "aggregate_epochs": main_e, "optimise": config.optimise,
        "test_views": len(ex.evaluator().cameras), "boundary_views": len(ex.evaluator().boundary_names),
        "devices": len(ex.tasks), "reused_devices": list(ex.reused),
    }
    # process CPU time (all threads) beside wall time: on a shared machine wall time overstates cost
    result["timing"] = {"devices_s": devices_s, "total_s": time.perf_counter() - t_all,
                        "total_cpu_s": time.process_time() - cpu_all, **ex.timings}
    result["privacy"] = audits
    result["gains"] = {
        "aggregate_minus_merge_psnr": result["aggregate"]["psnr"] - result["merge"]["psnr"],
        "aggregate_minus_merge_boundary_psnr": (None if result["merge"]["boundary_psnr"] is None else
                                                result["aggregate"]["boundary_psnr"] - result["merge"]["boundary_psnr"]),
        "aggregate_minus_merge_footprint_boundary_psnr": (
            None if not result["merge_footprint"] or result["merge_footprint"]["boundary_psnr"] is None else
            result["aggregate"]["boundary_psnr"] - result["merge_footprint"]["boundary_psnr"]),
        "centralized_minus_aggregate_psnr": (None if result["centralized"] is None else
                                             result["centralized"]["psnr"] - result["aggregate"]["psnr"]),
    }
    write_json(out / "fusion.json", result)
    write_json(out / "fusion_metrics.json", metrics)
    g = result["gains"]
    md = ["# Fusion experiment (Table III, Figs. 11-12)", "",
          f"Scene `{config.scene}`, system `{config.system}`, ARP plan over {len(ex.tasks)} devices; device "
          f"training {tc.schedule().total} steps; {result['settings']['test_views']} test views of which "
          f"{result['settings']['boundary_views']} are boundary views. Seconds are host time on this machine.", "",
          *table_lines(result), "",
          *[f"- **{m['method']} did not run**: {m['reason']}" for m in result["missing"]], "",
          f"Aggregate − merge: {fmt(g['aggregate_minus_merge_psnr'])} dB over all test views, "
          f"{fmt(g['aggregate_minus_merge_boundary_psnr'])} dB on boundary views; centralized − aggregate: "
          f"{fmt(g['centralized_minus_aggregate_psnr'])} dB.", "",
          f"Device training took {devices_s:.1f} s; the whole experiment {result['timing']['total_s']:.1f} s wall "
          f"({result['timing']['total_cpu_s']:.1f} s of process CPU time).", "",
          "![epochs](fig11_epochs.png)", "", "![boundary](fig12_boundary.png)", ""]
    write_text(out / "fusion.md", "\n".join(md))
    log(f"fusion: merge {fmt(result['merge']['psnr'])} dB, aggregate {fmt(result['aggregate']['psnr'])} dB, "
        f"centralized {fmt(result['centralized']['psnr']) if result['centralized'] else 'n/a'} dB; wrote {out}")
    return result
