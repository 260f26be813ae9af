"""``radiant demo``: the embedded default — synthetic aerial scene, plan with System 2, the whole
hierarchy locally, evaluation, and merge against aggregate on the same device models."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from radiant.experiments.fusion import boundary_crops, figures, fusion_seconds
from radiant.plan.system import resolve_system_path
from radiant.runtime.executor import Pipeline, RunConfig, make_executor, print_log
from radiant.runtime.report import fmt, metrics_table, write_run_report
from radiant.runtime.store import write_json

#: Demo sizes: devices trained as a reconstruction needs, not a thumbnail (issue 16: at least
#: 160×120 and 2,000 steps for a mean device), within minutes on 2 cores (measured figures:
#: docs/hierarchy.md). The steps follow each device's images, as ``radiant run``'s default
#: rule: under a fixed count a device's time hardly grows with its images, and the fastest plan
#: gave the two fastest devices every image and left three of the four edges empty.
DEMO_CAMERAS = 120
DEMO_STEPS_PER_IMAGE = 170  # the mean share of System 2 (105 training images over 9 devices): ~2,000 steps
DEMO_STEPS_SCALER = 1.0
DEMO_EPOCHS = 3
DEMO_DOWNSCALE = 1.0  # the synthetic images at their own 160×120


def add_size_options(p: argparse.ArgumentParser) -> None:
    """``--steps-per-image``, ``--steps-scaler``, ``--epochs`` and ``--downscale`` at the demo's sizes
    (``radiant demo`` and ``python -m radiant.bench runtime``, which times the demo's run)."""
    p.add_argument("--steps-per-image", type=int, default=DEMO_STEPS_PER_IMAGE,
                   help=f"device training steps per image of its share (default {DEMO_STEPS_PER_IMAGE})")
    p.add_argument("--steps-scaler", type=float, default=DEMO_STEPS_SCALER,
                   help=f"every device step count × this (default {DEMO_STEPS_SCALER:g})")
    p.add_argument("--epochs", type=int, default=DEMO_EPOCHS,
                   help=f"aggregation epochs at edges and cloud (default {DEMO_EPOCHS})")
    p.add_argument("--downscale", type=float, default=DEMO_DOWNSCALE,
                   help=f"train and evaluate on images downscaled by this factor (default {DEMO_DOWNSCALE:g})")


def run_demo(out: Path, *, cameras: int = DEMO_CAMERAS, steps_per_image: int = DEMO_STEPS_PER_IMAGE,
             steps_scaler: float = DEMO_STEPS_SCALER, epochs: int = DEMO_EPOCHS, downscale: float = DEMO_DOWNSCALE, system: str = "system2", seed: int = 0, num_threads: int | None = None,
             progress: bool = True, log=print_log, executor: str = "ray") -> dict:
    from radiant.data.synth import made_with, make_synthetic_scene

    t_all = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scene_dir = out / "scene"
    made = made_with(scene_dir)
    if made == (cameras, seed):
        log(f"reusing the synthetic scene in {scene_dir}")
    else:
        was = "" if made is None else f" (the one there was made with {made[0]} cameras, seed {made[1]})"
        log(f"making the synthetic aerial scene ({cameras} cameras, seed {seed}) in {scene_dir}{was}")
        make_synthetic_scene(scene_dir, seed=seed, cameras=cameras, progress=progress)
    cfg = RunConfig(scene=scene_dir, system=resolve_system_path(system), out=out, step_rule="per_image",
                    steps_per_image=steps_per_image, steps_scaler=steps_scaler, epochs=epochs, downscale=downscale, seed=seed, num_threads=num_threads,
                    progress=progress and executor == "local", schedule="short",
                    executor=executor)  # type: ignore[arg-type]
    ex = make_executor(cfg, log)
    try:
        return _demo(ex, out, epochs, t_all, log)
    finally:
        ex.runner.shutdown()


def _demo(ex: Pipeline, out: Path, epochs: int, t_all: float, log) -> dict:
    res = ex.run()
    metrics, latency = res["metrics"], res["latency"]
    log("demo: the same device models fused by merge, for comparison")
    o = ex.fuse("merge", "merge", 0, 0).whole("demo: the merge for comparison")
    merge_metrics = ex.evaluate(o.model)
    crops = boundary_crops(ex, {"merge": o.model, "aggregate": ex.outcome.model},
                           {"merge": merge_metrics, "aggregate": metrics}, out / "merge_vs_aggregate.png")
    agg_fig = figures(metrics, metrics["gaussians"], fusion_seconds(ex.outcome))
    merge_fig = figures(merge_metrics, len(o.model), fusion_seconds(o))
    metrics["comparison"] = {"aggregate": agg_fig, "merge": merge_fig, "crops": crops}
    write_json(out / "metrics.json", metrics)
    extra = ["## Merge against aggregate", "",
             "The same device models fused two ways: merge (cut to the RTP strips at the edges and the ARP "
             f"regions at the cloud, then concatenate) and aggregate ({epochs} epochs of synthetic-view "
             "retraining at the edges and the cloud).", "",
             "| fusion | PSNR all | PSNR boundary | SSIM | LPIPS | Gaussians | fusion host s |", "|---|---|---|---|---|---|---|"]
    for label, f in (("merge", merge_fig), ("aggregate", agg_fig)):
        extra.append(f"| {label} | {fmt(f['psnr'])} | {fmt(f['boundary_psnr'])} | {fmt(f['ssim'], 3)} | "
                     f"{fmt(f['lpips'], 3)} | {f['gaussians']} | {fmt(f['seconds'], 1)} |")
    extra += ["", "Merge, per view group:", "", *metrics_table([("all", merge_metrics["overall"]),
                                                           ("boundary", merge_metrics["boundary"]),
                                                           ("interior", merge_metrics["interior"])]), ""]
    if crops.get("view"):
        extra += ["![merge vs aggregate](merge_vs_aggregate.png)", "",
                  f"Boundary view {crops['view']}: the boundary view with the median gain "
                  f"({crops['gain_db']:+.2f} dB) over {crops['boundary_views']} boundary views.", ""]
    extra += [f"Whole demo: {time.perf_counter() - t_all:.1f} s host time on this machine.", ""]
    write_run_report(out, ex, ex.outcome, metrics, latency, extra)
    log(f"demo: aggregate {fmt(agg_fig['psnr'])} dB / merge {fmt(merge_fig['psnr'])} dB overall; "
        f"boundary {fmt(agg_fig['boundary_psnr'])} / {fmt(merge_fig['boundary_psnr'])} dB; "
        f"{time.perf_counter() - t_all:.0f} s; see {out / 'report.md'}")
    return metrics
