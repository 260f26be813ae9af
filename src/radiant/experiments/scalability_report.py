"""The scalability experiment's figures (issue 14): its checks from the three runs' metrics and
latency documents, the per-view differences with their intervals, the report and the plans figure.
The runs themselves are :mod:`radiant.experiments.scalability`'s."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

#: Targets of issue 14 (quality: dB; latency: extension / full run, emulated end to end).
OLD_AREA_CHANGE_DB = 0.1
NEW_AREA_GAP_DB = 0.5
LATENCY_RATIO = 0.40


def _emulated(latency: dict[str, Any]) -> float:
    return float(latency["end_to_end"]["emulated_s"])


def _compute_s(device: dict[str, Any], figure: str) -> float:
    st = device.get("stages", {})
    return sum(float((st.get(k) or {}).get(figure) or 0.0) for k in ("init", "train"))


def work_figures(ext_latency: dict[str, Any], full_latency: dict[str, Any]) -> dict[str, Any]:
    """What the devices did in each run (latency.json ``devices``): images, steps, device CPU seconds
    on this host (init + train, emulated × class speed) and emulated compute seconds. Their sums are
    the device work the extension saves; the end-to-end ratio is set by the slowest device and the
    fusions after it."""
    out: dict[str, Any] = {}
    for key, lat in (("extension", ext_latency), ("full_run", full_latency)):
        devs = list(lat.get("devices", {}).values())
        out[key] = {"devices": len(devs), "images": sum(int(d.get("cameras") or 0) for d in devs),
                    "steps": sum(int(d.get("steps") or 0) for d in devs),
                    "device_cpu_s": sum(_compute_s(d, "emulated_s") * float(d.get("speed", 1.0)) for d in devs),
                    "device_emulated_s": sum(_compute_s(d, "emulated_s") for d in devs),
                    "slowest_device_emulated_s": max((float(d["total"]["emulated_s"]) for d in devs), default=0.0),
                    "cloud_aggregate_emulated_s": float(
                        ((lat.get("cloud") or {}).get("stages", {}).get("aggregate") or {}).get("emulated_s") or 0.0),
                    "end_to_end_emulated_s": _emulated(lat)}
    e, f = out["extension"], out["full_run"]
    out["device_cpu_saved_s"] = f["device_cpu_s"] - e["device_cpu_s"]
    out["device_cpu_ratio"] = e["device_cpu_s"] / f["device_cpu_s"] if f["device_cpu_s"] > 0 else None
    out["images_ratio"] = e["images"] / f["images"] if f["images"] else None
    return out


def per_view(ext: dict[str, Any], full: dict[str, Any], groups: dict[str, list[str]]) -> list[dict[str, Any]]:
    """Every test view's PSNR in the extension and the full run, with its area group."""
    e = {v["name"]: v for v in ext.get("views", [])}
    f = {v["name"]: v for v in full.get("views", [])}
    return [{"name": n, "group": g, "extension_psnr": e.get(n, {}).get("psnr"), "full_run_psnr": f.get(n, {}).get("psnr")}
            for g, names in groups.items() for n in names]


def paired_difference(rows: list[dict[str, Any]], group: str) -> dict[str, Any]:
    """The per-view PSNR differences (extension − full run) of ``group``'s views in ``rows``
    (:func:`per_view`): their number, mean and the 95 % Student-t interval of the mean (None below two
    views). With a handful of views the interval says how much of a gap is the views' spread."""
    import statistics

    from scipy import stats

    d = [float(r["extension_psnr"]) - float(r["full_run_psnr"]) for r in rows
         if r["group"] == group and r["extension_psnr"] is not None and r["full_run_psnr"] is not None]
    if not d:
        return {"n_views": 0, "mean_db": None, "ci95_db": None}
    mean = statistics.fmean(d)
    if len(d) < 2:
        return {"n_views": 1, "mean_db": mean, "ci95_db": None}
    half = float(stats.t.ppf(0.975, len(d) - 1)) * statistics.stdev(d) / math.sqrt(len(d))
    return {"n_views": len(d), "mean_db": mean, "ci95_db": [mean - half, mean + half]}


def _gap(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else float(a) - float(b)


def scalability_figures(ext: dict[str, Any], full: dict[str, Any], ext_latency: dict[str, Any],
                        full_latency: dict[str, Any]) -> dict[str, Any]:
    """Issue 14's checks from the extension's metrics (with ``before_extension``), the full run's
    metrics on the same area groups, and both runs' latency documents."""
    before = ext["before_extension"]["old_area"]["psnr"]
    change = _gap(ext["old_area"]["psnr"], before)
    new_gap = _gap(ext["new_area"]["psnr"], full["new_area"]["psnr"])
    seam_gap = _gap(ext["seam"]["psnr"], full["seam"]["psnr"])
    ratio = _emulated(ext_latency) / _emulated(full_latency)

    def unchanged(change_db: float | None) -> bool | None:  # the old area: either way
        return None if change_db is None else abs(change_db) <= OLD_AREA_CHANGE_DB

    def not_worse(gap_db: float | None) -> bool | None:  # new area and seam: no worse than the full run
        return None if gap_db is None else gap_db >= -NEW_AREA_GAP_DB

    return {
        "old_area": {"before_psnr": before, "after_psnr": ext["old_area"]["psnr"], "change_db": change,
                     "n_views": ext["old_area"]["n_views"], "target_db": OLD_AREA_CHANGE_DB,
                     "met": unchanged(change)},
        "new_area": {"extension_psnr": ext["new_area"]["psnr"], "full_run_psnr": full["new_area"]["psnr"],
                     "gap_db": new_gap, "n_views": ext["new_area"]["n_views"], "target_db": NEW_AREA_GAP_DB,
                     "met": not_worse(new_gap)},
        "seam_views": {"extension_psnr": ext["seam"]["psnr"], "full_run_psnr": full["seam"]["psnr"],
                       "gap_db": seam_gap, "n_views": ext["seam"]["n_views"], "target_db": NEW_AREA_GAP_DB,
                       "met": not_worse(seam_gap)},
        "overall": {"extension_psnr": ext["overall"]["psnr"], "full_run_psnr": full["overall"]["psnr"]},
        "latency": {"extension_emulated_s": _emulated(ext_latency), "full_run_emulated_s": _emulated(full_latency),
                    "ratio": ratio, "target_ratio": LATENCY_RATIO, "met": ratio <= LATENCY_RATIO},
    }


def quality_checks_met(doc: dict[str, Any]) -> bool:
    """Whether the extension kept the old area and matched the full run on the new area and the seam
    (the quality half of issue 14: what Table II's scalability column rests on)."""
    return all(doc[k]["met"] is True for k in ("old_area", "new_area", "seam_views"))


def _f(v: float | None, nd: int = 2, signed: bool = False) -> str:
    return "—" if v is None else f"{v:+.{nd}f}" if signed else f"{v:.{nd}f}"


def _yes(met: bool | None) -> str:
    return "n/a" if met is None else "met" if met else "**not met**"


def report_lines(doc: dict[str, Any]) -> list[str]:
    o, n, s, lat = doc["old_area"], doc["new_area"], doc["seam_views"], doc["latency"]
    c = doc["config"]
    return [
        "# Scalability: a new area added to a finished run", "",
        f"Base survey of {c['cameras']} synthetic cameras, a new area east of it ({c['fraction']} of its area), "
        f"devices trained {_f(c.get('steps_per_image', 100) * c['steps_scaler'], 0)} steps per image (per-image "
        f"step rule) at 1/{c['downscale']:g} of 160×120, "
        f"{c['epochs']} aggregation epochs; profile `{c['profile']}`. The extension trains only the new area's "
        "devices and retrains the old model only near the seam; the full run trains the whole grown survey "
        "from scratch. Both scored on the same test views.", "",
        "![regions before and after the extension](plans.png)", "",
        "| test views | extension | reference | difference | target |", "|---|---|---|---|---|",
        f"| old area ({o['n_views']}) | {_f(o['after_psnr'])} dB | {_f(o['before_psnr'])} dB (before) | "
        f"{_f(o['change_db'], signed=True)} dB | change ≤ {o['target_db']} dB: {_yes(o['met'])} |",
        f"| new area ({n['n_views']}) | {_f(n['extension_psnr'])} dB | {_f(n['full_run_psnr'])} dB (full run) | "
        f"{_f(n['gap_db'], signed=True)} dB | at most {n['target_db']} dB below: {_yes(n['met'])} |",
        f"| seam ({s['n_views']}) | {_f(s['extension_psnr'])} dB | {_f(s['full_run_psnr'])} dB (full run) | "
        f"{_f(s['gap_db'], signed=True)} dB | at most {s['target_db']} dB below: {_yes(s['met'])} |", "",
        *interval_lines(n, s),
        "| emulated end to end | extension | full run | ratio | target |", "|---|---|---|---|---|",
        f"| latency.json `end_to_end.emulated_s` | {_f(lat['extension_emulated_s'], 1)} s | "
        f"{_f(lat['full_run_emulated_s'], 1)} s | {100 * lat['ratio']:.0f} % | ≤ {100 * lat['target_ratio']:.0f} %: "
        f"{_yes(lat['met'])} |", "",
        *work_lines(doc.get("work")),
        f"Whole experiment: {doc['seconds']:.0f} s host time. Runs: `base_run/`, `extension/`, `full_run/`.", "",
    ]


def interval_lines(new_area: dict[str, Any], seam: dict[str, Any]) -> list[str]:
    """One sentence on the per-view differences and their 95 % intervals (when they were computed)."""
    parts = []
    for label, row in (("new area", new_area), ("seam", seam)):
        d = row.get("per_view_difference")
        if not d or d["mean_db"] is None:
            continue
        ci = d["ci95_db"]
        span = f" (95 % interval {_f(ci[0], signed=True)} to {_f(ci[1], signed=True)} dB)" if ci else ""
        views = "view" if d["n_views"] == 1 else "views"
        parts.append(f"{label} {_f(d['mean_db'], signed=True)} dB{span} on {d['n_views']} {views}")
    if not parts:
        return []
    return ["Per-view PSNR differences, extension − full run, mean of the views: " + "; ".join(parts) +
            ". The checks above are on the groups' PSNR; the intervals say how much of a gap the views' "
            "spread alone could make.", ""]


def work_lines(work: dict[str, Any] | None) -> list[str]:
    if not work:
        return []
    e, f = work["extension"], work["full_run"]
    rows = [("device images", e["images"], f["images"], "{:d}"), ("device steps", e["steps"], f["steps"], "{:d}"),
            ("device CPU s (init + train)", e["device_cpu_s"], f["device_cpu_s"], "{:.1f}"),
            ("slowest device, emulated s", e["slowest_device_emulated_s"], f["slowest_device_emulated_s"], "{:.1f}"),
            ("cloud aggregation, emulated s", e["cloud_aggregate_emulated_s"], f["cloud_aggregate_emulated_s"],
             "{:.1f}")]
    out = ["| work | extension | full run | ratio |", "|---|---|---|---|"]
    for name, a, b, fmt in rows:
        out.append(f"| {name} | {fmt.format(a)} | {fmt.format(b)} | {_f(a / b if b else None)} |")
    return [*out, "", f"The extension saved {work['device_cpu_saved_s']:.1f} device CPU seconds.", ""]


def plot_plans(before: dict[str, Any], after: dict[str, Any], path: Path) -> None:
    """The regions of the base plan, and of the extended one (new regions hatched)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from radiant.figures import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True, sharey=True)
    for ax, plan, title in ((axes[0], before, "before: the base run's regions"),
                            (axes[1], after, "after: old regions kept, new ones hatched")):
        for i, region in enumerate(plan["regions"]):
            colour = f"C{i % 10}"
            for part in region.get("parts") or [[region["polygon"]]]:
                ring = part[0]
                xs, ys = [p[0] for p in ring], [p[1] for p in ring]
                ax.fill(xs, ys, color=colour, alpha=0.35, hatch="//" if region.get("new") else None,
                        edgecolor=colour)
            x, y = region["position"]
            ax.plot([x], [y], marker="^", color=colour, markersize=8)
            ax.annotate(region["edge"], (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    save_figure(fig, path)
    plt.close(fig)
