"""Human-readable output of a run: report.md and its figures (latency breakdown, crops)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from radiant._text import counted
from radiant.figures import save_figure
from radiant.runtime.calibration import age_text
from radiant.runtime.store import write_text


def fusion_line(outcome) -> str:
    """What each fusion did at the edges and the cloud, Gaussians in to out: the owned aggregation's
    epochs by the stopping rule, ownership and compaction; the paper's epochs and pruning; a merge's
    cut (``FusionOutput.details``)."""
    parts = [(e, r.fusion) for e, r in outcome.edge_results.items() if r.fusion]
    if outcome.cloud.fusion:
        parts.append(("cloud", outcome.cloud.fusion))
    if not parts:
        return ""
    return "; " + ", ".join(f"{n}: {fusion_summary(f)}" for n, f in parts)


def fusion_summary(f: dict) -> str:
    """One fusion's ``details`` in words (see :func:`fusion_line`)."""
    counts = f"{f.get('gaussians_in')} -> {f.get('gaussians_out')} Gaussians"
    if "stopped" in f:  # the owned aggregation
        return (f"{counted(f['epochs'], 'epoch')} ({f['stopped']}), {f['views']}/{f['views_total']} views, "
                f"{f['dropped_by_ownership']} dropped by ownership, "
                f"{f['compacted_transparent'] + f['compacted_unseen']} compacted, {counts}")
    if "pruned_transparent" in f:  # the paper's aggregation
        return (f"{counted(f['epochs'], 'epoch')} over {f['views']} views, {f['pruned_transparent']} transparent "
                f"pruned, {counts}")
    if "dropped_by_cut" in f:
        return f"merged by region, {f['dropped_by_cut']} cut away, {counts}"
    return f"merged by footprint, {f['dropped_by_ownership']} dropped by ownership, {counts}"


def _rest_of(timings: dict[str, float]) -> str:
    """The host time the listed stages leave over (figures, the model's export, the files), so that
    the breakdown adds up to the total."""
    parts = ("setup_s", "plan_s", "devices_and_fusion_s", "evaluate_s")
    if timings.get("total_s") is None or any(timings.get(k) is None for k in parts):
        return ""
    rest = timings["total_s"] - sum(timings[k] for k in parts)
    return f", figures, export and files {rest:.1f} s" if rest >= 0.05 else ""


def _mode_text(mode: str, epochs: int) -> str:
    """``aggregate (3 epochs)``; a merge retrains nothing, so it has no epochs to show."""
    return f"{mode} ({counted(epochs, 'epoch')})" if mode == "aggregate" else f"{mode} (no retraining)"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "inf"
        return f"{x:.{nd}f}"
    return str(x)


def plot_latency(latency: dict, path: Path) -> None:
    """Stacked bars of every device's, edge's and the cloud's emulated stages, in the order of the
    dependency graph (an edge's bar starts when its slowest device finished)."""
    plt = _plt()
    rows: list[tuple[str, float, list[tuple[str, float]]]] = []
    edge_of: dict[str, list[str]] = {}
    for name, d in latency["devices"].items():
        edge_of.setdefault(d["parent"], []).append(name)
        st = d["stages"]
        rows.append((name, 0.0, [(k, st[k]["emulated_s"]) for k in ("init", "train", "upload") if k in st]))
    for name, e in latency["edges"].items():
        start = max((latency["devices"][d]["total"]["emulated_s"] for d in edge_of.get(name, [])), default=0.0)
        rows.append((name, start, [(k, e["stages"][k]["emulated_s"]) for k in ("aggregate", "upload")]))
    c = latency["cloud"]
    start = max((e["total"]["emulated_s"] for e in latency["edges"].values()), default=0.0)
    rows.append(("cloud", start, [("aggregate", c["stages"]["aggregate"]["emulated_s"])]))
    colors = {"init": "#8da0cb", "train": "#66c2a5", "upload": "#fc8d62", "aggregate": "#e78ac3"}
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.2))
    seen = set()
    for i, (_name, start, stages) in enumerate(rows):
        x = start
        for k, v in stages:
            ax.barh(i, v, left=x, color=colors[k], label=k if k not in seen else None, edgecolor="white")
            seen.add(k)
            x += v
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[0] for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("emulated time (s): compute = CPU time per thread (at most the wall time) / class speed, "
                  "transfer = bytes / bandwidth")
    pred = latency["end_to_end"].get("predicted_s")
    if pred:
        ax.axvline(pred, color="k", ls="--", lw=1, label="plan's prediction")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"latency breakdown (end-to-end {latency['end_to_end']['emulated_s']:.1f} s emulated)")
    save_figure(fig, path)
    plt.close(fig)


def plot_crops(images: Sequence[tuple[str, np.ndarray]], path: Path, title: str = "") -> None:
    """Images side by side with their labels (e.g. ground truth, merge, aggregate)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(images), figsize=(3.2 * len(images), 3.0))
    axes = np.atleast_1d(axes)
    for ax, (label, img) in zip(axes, images, strict=True):
        ax.imshow(np.clip(img, 0, 1))
        ax.set_title(label, fontsize=9)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path)
    plt.close(fig)


def metrics_table(rows: Sequence[tuple[str, dict]]) -> list[str]:
    out = ["| views | n | PSNR (dB) | SSIM | LPIPS |", "|---|---|---|---|---|"]
    for label, m in rows:
        out.append(f"| {label} | {m['n_views']} | {fmt(m['psnr'])} | {fmt(m['ssim'], 3)} | {fmt(m['lpips'], 3)} |")
    return out


def held_line(held: dict[str, int] | None) -> str:
    """What report.md says of the CPUs edges held while they fused (latency.json ``edge_fusion_cpus``)."""
    if not held:
        return ""
    cpus = " or ".join(str(c) for c in sorted(set(held.values())))
    return (f" and a core is free: {', '.join(sorted(held))} share a node with devices and fuse on {cpus} "
            "CPU(s) held for the fusion, never beside more devices than the node has cores")


def profile_line(profile: dict | None) -> str:
    if not profile:
        return "- cost profile: n/a"
    what = {"calibrated": "calibrated on this host for this run's configuration",
            "cached": "calibrated earlier on this host for this configuration (cache reused)",
            "file": "given with --profile", "assumed": "the system file's assumed classes"}[profile["source"]]
    line = f"- cost profile: {what} (`{profile.get('path')}`)"
    if profile["source"] == "cached" and profile.get("age_h") is not None:
        line += (f", measured {age_text(profile['age_h'])} before this run ({profile.get('measured_at')}; "
                 f"`--recalibrate` measures it again)")
    if profile["source"] == "calibrated":
        share = profile.get("share_of_run")
        fell_back = list(profile.get("fallback_counts") or [])
        measured = sorted([*profile.get("counts", []), *fell_back])
        note = (f" ({', '.join(map(str, fell_back))} with SfM fallen back to random points, not fitted)"
                if fell_back else "")
        line += (f"; measuring {measured} images{note} took {fmt(profile['host_s'], 1)} s"
                 + (f", {share:.1%} of the run's host wall time" if share is not None else ""))
    fitted = list(profile.get("fitted_fallback") or [])
    if fitted:
        line += (f". **SfM fell back to random points on the counts {fitted} and they were fitted** (fewer than "
                 "two counts triangulated): the profile prices random-point jobs, and devices whose SfM "
                 "succeeds may take far from their prices")
    return line


def prediction_lines(latency: dict) -> list[str]:
    """Every device, edge and the cloud: emulated beside predicted, stage by stage, and their ratio."""
    def pair(st: dict | None) -> str:
        if st is None:
            return ""
        r = st.get("ratio")
        return f"{fmt(st['emulated_s'], 1)} / {fmt(st['predicted_s'], 1)}" + (f" ({r:.2f})" if r is not None else "")

    L = ["Prediction against outcome (emulated / predicted seconds, ratio in brackets):", "",
         "| node | init | train | aggregate | upload | total |", "|---|---|---|---|---|---|"]
    rows = [*latency["devices"].items(), *latency["edges"].items(), ("cloud", latency["cloud"])]
    for name, d in rows:
        st = d["stages"]
        L.append(f"| {name} | {pair(st.get('init'))} | {pair(st.get('train'))} | {pair(st.get('aggregate'))} | "
                 f"{pair(st.get('upload'))} | {pair(d['total'])} |")
    e2e = latency["end_to_end"]
    L.append(f"| **end to end** | | | | | {pair(e2e)} |")
    reg = latency.get("regions")
    if reg:
        idle = reg.get("idle") or []
        L += ["", f"Region imbalance max|T^m − mean| / mean: {fmt(reg['imbalance_emulated'], 3)} emulated, "
                  f"{fmt(reg['imbalance_predicted'], 3)} predicted"
                  + (f", over the regions with cameras ({', '.join(idle)} left idle by the plan)." if idle else ".")]
    for name, why in latency.get("departures", {}).items():
        L.append(f"- {name} departed from the cost model: {'; '.join(why)} (reported, not corrected)")
    return L


def run_report_lines(ex: Any, outcome: Any, metrics: dict, latency: dict) -> list[str]:
    cfg = ex.cfg
    pj = ex.plan_json
    tc = ex.settings.train_config()
    L = [
        "# Radiant run",
        "",
        f"- scene: `{cfg.scene}` ({len(ex.scene.cameras)} images, {len(ex.train_names)} train, "
        f"{len(ex.scene.test_cameras)} test, downscale {cfg.downscale:g})",
        f"- system: `{Path(cfg.system).resolve()}`; planner: {cfg.planner}",
        (f"- device training: {tc.schedule().total} steps (iters {tc.iters} × steps_scaler {tc.steps_scaler:g})"
         if cfg.step_rule == "fixed" else
         f"- device training: {cfg.steps_per_image} steps per image × steps_scaler {cfg.steps_scaler:g} "
         f"(step rule per_image), {cfg.schedule} schedule"),
        f"- device densification: absgrad {tc.absgrad}, grow_grad2d {tc.grow_grad2d:g} (the same for every device "
        f"and the experiments' centralized baseline)",
        profile_line(latency.get("profile")),
        f"- fusion: edges {_mode_text(outcome.edge_results[next(iter(outcome.edge_results))].mode, ex.settings.edge_epochs())}"
        f", cloud {_mode_text(outcome.cloud.mode, ex.settings.cloud_epochs())}, "
        f"{cfg.aggregation} aggregation" + fusion_line(outcome),
        f"- executor: {cfg.executor}"
        + (" (every role a Ray actor; devices in parallel, each edge fusing as soon as its devices are done"
           + held_line(latency.get("edge_fusion_cpus")) + ")"
           if cfg.executor == "ray" else " (every role in one process, one after another)"),
        f"- host wall time of this run: {fmt(ex.timings.get('total_s'), 1)} s (setup "
        f"{fmt(ex.timings.get('setup_s'), 1)} s, planning {fmt(ex.timings.get('plan_s'), 1)} s, devices and "
        f"fusion {fmt(ex.timings.get('devices_and_fusion_s'), 1)} s, evaluation {fmt(ex.timings.get('evaluate_s'), 1)} s"
        f"{_rest_of(ex.timings)})",
        "",
        "## Plan",
        "",
        "![plan](plan.png)",
        "",
        "| edge | cameras | devices (cameras) | predicted T^m (s) |",
        "|---|---|---|---|",
    ]
    failed = latency.get("failed") or {}
    for r in pj["regions"]:
        devs = ", ".join(f"{d['device']} ({len(d['cameras'])}{'; **failed**, missing' if d['device'] in failed else ''})"
                         for d in r["devices"])
        L.append(f"| {r['edge']} | {len(r['cameras'])} | {devs} | {fmt(r['predicted']['total'], 1)} |")
    imb = pj["imbalance"]
    balance = (f"ARP imbalance: {fmt(imb[0], 3)} at the start, {fmt(pj['final_imbalance'], 3)} in the plan it "
               f"kept ({pj.get('arp', {}).get('iterations', 0)} iterations)" if pj["planner"] == "radiant"
               else f"Imbalance of the {pj['planner']} plan: {fmt(pj['final_imbalance'], 3)}")
    L += ["", f"{balance} (over the regions given cameras); predicted end-to-end latency "
              f"{fmt(pj['predicted_latency'], 1)} s.", ""]
    L += ["## Device initialisation", "",
          "SfM on each device's own images, at up to --sfm-max-size pixels on the long side (docs/sfm.md).", "",
          "| device | images | SfM image long side (px) | verified pairs | initial points | method |",
          "|---|---|---|---|---|---|"]
    for name, d in latency["devices"].items():
        pairs = d.get("verified_pairs")
        L.append(f"| {name} | {d.get('cameras')} | {d.get('sfm_long_side') or '-'} | "
                 f"{'-' if pairs is None else pairs} | {d.get('points')} | {d.get('init_method')} |")
    L.append("")
    L += ["## Latency", "",
          "Host = measured wall time on this machine; emulated = on the modelled hardware (compute: CPU time per "
          "thread, capped at the wall time, / class speed; transfers: bytes / bandwidth); predicted = the plan's "
          "cost model.", "",
          "![latency](latency.png)", "",
          "| node | class | cameras | Gaussians | init host / emul. (s) | train host / emul. (s) | upload emul. (s) "
          "| total emul. (s) | predicted (s) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, d in latency["devices"].items():
        st = d["stages"]
        L.append(f"| {name}{' (reused)' if d.get('reused') else ''} | {d.get('device_class')} | {d.get('cameras')} | "
                 f"{d.get('gaussians')} | {fmt(st['init']['host_s'], 1)} / {fmt(st['init']['emulated_s'], 1)} | "
                 f"{fmt(st['train']['host_s'], 1)} / {fmt(st['train']['emulated_s'], 1)} | "
                 f"{fmt(st['upload']['emulated_s'], 2)} | {fmt(d['total']['emulated_s'], 1)} | "
                 f"{fmt(d['total']['predicted_s'], 1)} |")
    for name, e in latency["edges"].items():
        st = e["stages"]
        L.append(f"| {name} (edge, {e.get('mode')}) | | | {e.get('gaussians')} | | aggregate "
                 f"{fmt(st['aggregate']['host_s'], 1)} / {fmt(st['aggregate']['emulated_s'], 1)} | "
                 f"{fmt(st['upload']['emulated_s'], 2)} | {fmt(e['total']['emulated_s'], 1)} | "
                 f"{fmt(e['total']['predicted_s'], 1)} |")
    for name in failed:  # (no figures: the device or edge gave no result)
        if name not in latency["devices"] and name not in latency["edges"]:
            L.append(f"| {name} (**failed**: missing from the global model) | | | | | | | | |")
    c = latency["cloud"]
    L.append(f"| cloud ({c.get('mode')}) | | | {c.get('gaussians')} | | aggregate "
             f"{fmt(c['stages']['aggregate']['host_s'], 1)} / {fmt(c['stages']['aggregate']['emulated_s'], 1)} | | "
             f"{fmt(c['total']['emulated_s'], 1)} | {fmt(c['total']['predicted_s'], 1)} |")
    nodes = latency.get("nodes", {})
    if nodes:
        by_node: dict[str, list[str]] = {}
        for role, node in nodes.items():
            by_node.setdefault(node, []).append(role)
        L += ["", "Where each role ran (Ray node id, or `local`): "
              + "; ".join(f"`{n[:12]}`: {', '.join(sorted(r))}" for n, r in by_node.items()) + "."]
    resumed = {n: d["resumed_from_step"] for n, d in latency["devices"].items() if d.get("resumed_from_step")}
    if resumed:
        L += ["", "Resumed from a checkpoint after a crash: "
              + ", ".join(f"{n} (step {s})" for n, s in resumed.items()) + "."]
    e2e = latency["end_to_end"]
    L += [""] + prediction_lines(latency)
    L += ["", f"End to end: **{fmt(e2e['emulated_s'], 1)} s emulated**, {fmt(e2e['host_s'], 1)} s host "
              f"(as if every node had this host), {fmt(e2e['predicted_s'], 1)} s predicted; critical path "
              f"{' -> '.join(e2e['critical_path'])}.", ""]
    L += ["## Quality", "", f"Global model: {metrics['gaussians']} Gaussians. Boundary views: "
          f"{metrics['boundary_definition']}.", ""]
    L += metrics_table([("all", metrics["overall"]), ("boundary", metrics["boundary"]),
                        ("interior", metrics["interior"]), *[(f"region {r}", m) for r, m in metrics["regions"].items()]])
    if metrics.get("lpips_reason"):
        L += ["", f"LPIPS unavailable: {metrics['lpips_reason']}"]
    pv = latency["privacy"]
    L += ["", "## Privacy audit", "",
          f"{pv['messages']} messages through the transport; "
          + ("no image crossed a tier and the cloud received no device-level camera assignment." if pv["ok"]
             else "VIOLATIONS: " + "; ".join(pv["violations"])), ""]
    notes = list(metrics.get("notes", []))
    if ex.reused:
        notes.append(f"reused finished device results from an earlier run: {', '.join(ex.reused)}")
    if notes:
        L += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return L


def write_run_report(out: Path, ex: Any, outcome: Any, metrics: dict, latency: dict,
                     extra: Sequence[str] = ()) -> None:
    try:
        plot_latency(latency, out / "latency.png")
    except Exception as exc:  # a figure must never lose a run
        ex.log(f"latency figure not written: {exc}")
    lines = run_report_lines(ex, outcome, metrics, latency) + list(extra)
    write_text(out / "report.md", "\n".join(lines) + "\n")
