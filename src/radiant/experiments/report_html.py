"""``report.html`` of ``radiant experiment paper``: one self-contained page (inline CSS, images by
relative path beside it, no script, no network), every table and figure with one sentence on
what it shows, the host/emulated/predicted times labelled, the commands and the machine."""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from radiant.experiments.quality import PAPER_TABLE_II
from radiant.runtime.report import fmt
from radiant.runtime.store import write_text

CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}th,td{border:1px solid #bbb;padding:.25em .55em;text-align:right}
th{background:#eee}td:first-child,td:nth-child(2){text-align:left}.paper td{color:#555;font-style:italic}
figure{margin:1em 0}figcaption{font-size:.9em;color:#444}img{max-width:100%;border:1px solid #ddd}
.missing{color:#a00;font-weight:bold}code,pre{background:#f4f4f4;padding:.1em .3em}pre{padding:.6em;overflow-x:auto}"""


def esc(x: Any) -> str:
    return html.escape(str(x))


def table(head: Sequence[str], rows: Sequence[Sequence[Any]], cls: str = "") -> str:
    h = "".join(f"<th>{esc(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><tr>{h}</tr>{body}</table>'


def figure(src: str, caption: str) -> str:
    return f'<figure><img src="{esc(src)}" alt="{esc(caption)}"><figcaption>{esc(caption)}</figcaption></figure>'


def yn(flag: Any) -> str:
    return "yes" if flag else "no"


def _lanes_note(paper: dict) -> str:
    lanes = paper.get("lanes_s") or {}
    if not lanes:
        return ""
    walls = ", ".join(f"{t['wall_s']:.0f} s" for t in lanes.values())
    return f", {len(lanes)} processes training at once for {walls} before the report's pass (--jobs)"


def _stage_line(stages: dict[str, dict[str, str]]) -> str:
    """Which runs this invocation computed and which it read back (a rerun reuses finished ones)."""
    ran = [f"{sys} {m}" for sys, d in stages.items() for m, how in d.items() if how == "ran"]
    reused = sum(how == "reused" for d in stages.values() for how in d.values())
    return f"runs computed now: {', '.join(ran) if ran else 'none'}; {reused} finished runs reused."


def _system_of(figure_file: str) -> str:
    """``gantt_system2.png`` -> ``system2``, ``fig10_partition_my_system.png`` -> ``my_system``."""
    stem = Path(figure_file).stem
    for prefix in ("fig10_partition_", "gantt_", "fig11_", "fig12_"):
        if stem.startswith(prefix):
            return stem[len(prefix):]
    return stem.split("_")[-1]


def _plain(v: Any) -> Any:
    return [round(x, 2) for x in v] if isinstance(v, list) and all(isinstance(x, float) for x in v) else v


def quality_section(q: dict) -> str:
    rows = [[r["system"], r["method"], fmt(r["psnr"]), fmt(r["ssim"], 3), fmt(r["lpips"], 3),
             f"{fmt(r['boundary_psnr'])} ({r['boundary_views']})", r["gaussians"], yn(r["scalability"]),
             yn(r["privacy"])] for r in q["rows"]]
    lp = next((r.get("lpips_reason") for r in q["rows"] if r.get("lpips") is None and r.get("lpips_reason")), None)
    paper = [[f"{p['method']} (paper)", "Mill-19 Rubble", *p["rubble"], yn(p["scalability"]), yn(p["privacy"])]
             for p in PAPER_TABLE_II]
    paper += [[f"{p['method']} (paper)", "Mill-19 Building", *p["building"], yn(p["scalability"]), yn(p["privacy"])]
              for p in PAPER_TABLE_II]
    gaps = [[g["system"], fmt(g["centralized_minus_radiant_psnr"]), fmt(g["radiant_minus_fed3dgs_psnr"]),
             fmt(g["radiant_minus_merge_camera_boundary_psnr"]), fmt(g["radiant_minus_merge_footprint_boundary_psnr"])]
            for g in q["gaps"]]
    return "".join([
        "<h2>Quality (Table II)</h2>",
        "<p>PSNR, SSIM and LPIPS on the scene's held-out test views, and PSNR on the boundary views of each system's "
        "radiant plan (count in brackets); privacy is each run's own transport audit, scalability whether a new area "
        "can be added without retraining the rest.</p>",
        table(["system", "method", "PSNR", "SSIM", "LPIPS", "boundary PSNR", "Gaussians", "scalability", "privacy"], rows),
        f"<p>LPIPS: {esc(lp)}</p>" if lp else "",
        "<p>Differences in dB (positive: the first is higher):</p>",
        table(["system", "centralized − radiant", "radiant − fed3dgs", "radiant − merge-camera (boundary)",
               "radiant − merge-footprint (boundary)"], gaps),
        "<p>The paper's own Table II, for comparison only: Mill-19 scenes on GPUs, not our scene and not our runs.</p>",
        table(["method", "scene", "PSNR", "SSIM", "LPIPS", "scalability", "privacy"], paper, "paper"),
        figure("fig_quality.png", "PSNR of every method on all test views and on boundary views, one panel per system."),
    ])


def latency_section(lat: dict) -> str:
    rows = [[r["system"] or "—", r["method"], fmt(r["predicted_s"], 1), fmt(r["emulated_s"], 1), fmt(r["host_s"], 1)]
            for r in lat["rows"]]
    comps = [[c["system"], fmt(c["radiant_over_even_emulated_s"], 3), fmt(c["radiant_over_even_predicted_s"], 3),
              fmt(c["radiant_over_fed3dgs_emulated_s"], 3), fmt(c["radiant_over_fed3dgs_predicted_s"], 3)]
             for c in lat["comparisons"]]
    figs = [figure("fig9_latency.png", "End-to-end latency of even, radiant and Fed3DGS-style per system: emulated "
                                       "(solid) and predicted (hatched) seconds.")]
    figs += [figure(g, f"{_system_of(g)}: Gantt chart (emulated seconds) of the radiant run, devices then edges then "
                       "cloud, and of the Fed3DGS-style run, whose cloud fuses device models one after another.")
             for g in lat["figures"]["gantt"]]
    figs += [figure(p, f"{_system_of(p)}: the ARP partition, cameras coloured by region, each region's predicted and "
                       "emulated latency.") for p in lat["figures"]["partition"]]
    return "".join([
        "<h2>Latency (Figs. 9, 10)</h2>",
        "<p><b>predicted</b>: the plan's cost model, calibrated on this host; <b>emulated</b>: the modelled hardware "
        "(compute time per thread / device class speed, transfers bytes / bandwidth); <b>host</b>: measured on this "
        "machine, each node as if it had the machine to itself. The centralized row is its training on one node.</p>",
        table(["system", "method", "predicted s", "emulated s", "host s"], rows),
        "<p>Radiant's latency as a fraction of the baselines' (the paper: 0.79–0.81 of even, 0.20–0.30 of Fed3DGS):</p>",
        table(["system", "radiant / even (emulated)", "radiant / even (predicted)", "radiant / fed3dgs (emulated)",
               "radiant / fed3dgs (predicted)"], comps), *figs])


def convergence_section(c: dict) -> str:
    rows = [[k, c["iterations"][k], fmt(c["final"][k], 3), c["threshold"][k]] for k in c["imbalance"]]
    return "".join(["<h2>ARP convergence (Fig. 13)</h2>",
                    table(["system", "iterations", "final imbalance", "threshold"], rows),
                    figure("fig13_convergence.png", "ARP's predicted imbalance max|T^m − mean T| / mean T at every "
                                                    "iteration, one line per system.")])


def fusion_section(f: dict) -> str:
    parts = ["<h2>Fusion ablation (Table III, Figs. 11, 12)</h2>",
             "<p>The same device models of each radiant run fused by aggregate (synthetic-view retraining), by merge at "
             "the camera-position boundaries and by merge at the cameras' ground footprints.</p>"]
    for name, s in f["systems"].items():
        rows = [[k if k != "radiant" else "aggregate", fmt(v["psnr"]), fmt(v["ssim"], 3), fmt(v["lpips"], 3),
                 fmt(v["boundary_psnr"]), v["gaussians"]] for k, v in s["fusions"].items()]
        sweep = [[e["epochs"], fmt(e["psnr"]), fmt(e["boundary_psnr"]), e["gaussians"]] for e in s["epochs"]]
        # (with issue 17's aggregation an epoch count is the most it runs: a stopping rule may end it sooner)
        parts += [f"<h3>{esc(name)}</h3>", table(["fusion", "PSNR", "SSIM", "LPIPS", "boundary PSNR", "Gaussians"], rows),
                  table(["epochs (at most)", "PSNR", "boundary PSNR", "Gaussians"], sweep),
                  figure(s["figures"][0], "PSNR against aggregation epochs, with both merges on boundary views and the "
                                          "centralized model as reference lines."),
                  figure(s["figures"][1], "Ground truth and each fusion at the boundary view with the median gain of "
                                          "aggregate over the footprint merge (a typical view, not the best).")]
    return "".join(parts)


def write_report_html(out: Path, paper: dict) -> Path:
    m = paper["machine"]
    s = paper["settings"]
    missing = "".join(f'<p class="missing">{esc(x["method"])} on {esc(x["system"])} did not run: {esc(x["reason"])}</p>'
                      for x in paper.get("missing", []))
    body = "".join([
        "<h1>Radiant: the paper's evaluation</h1>",
        f"<p>Scene <code>{esc(s['scene'])}</code>, systems {esc(', '.join(s['systems']))}, scale "
        f"<b>{esc(s['scale']['name'])}</b> (images downscaled {esc(s['scale']['downscale'])}×, "
        f"{esc(s['scale']['device_steps_per_image'])} device steps per image, {esc(s['scale']['epochs'])} aggregation "
        f"epochs, centralized {esc(s['scale']['centralized_steps'])} steps). This invocation: {paper['wall_s']:.0f} s "
        f"wall on this machine ({paper['process_cpu_s']:.0f} s CPU{_lanes_note(paper)}); "
        f"{_stage_line(paper.get('stages', {}))}</p>",
        missing,
        quality_section(paper["quality"]), latency_section(paper["latency"]), convergence_section(paper["convergence"]),
        fusion_section(paper["fusion"]),
        "<h2>Reproduce</h2><pre>" + esc("\n".join(paper["commands"])) + "</pre>",
        "<h2>Machine</h2>", table(["what", "value"], [[k, _plain(v)] for k, v in m.items()]),
    ])
    doc = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>Radiant evaluation</title><link rel="icon" href="data:,">'
           f"<style>{CSS}</style></head><body>{body}</body></html>\n")
    path = Path(out) / "report.html"
    write_text(path, doc)
    return path
