"""Where the decibels go (issue 17): ``python -m radiant.bench hierarchy --out DIR [options]``.

One plan, every device trained once (kept in ``DIR/devices``, so a rerun with the same settings
reuses them), then:

1. **devices** — each device model against the centralized model (``--centralized PLY``, e.g.
   ``python -m radiant.bench train --steps-scaler 0.35 --out D``) on the test views whose ground
   footprint lies inside the device's coverage (at least ``INSIDE`` of its area), split into those
   taken near the device's own cameras and the far ones (``NEAR_SPACINGS``), and on the device's
   own training views; Gaussians per training image and per m² of coverage;
2. **fusions** of the same device models: plain concatenation (0 epochs), edge aggregation alone
   (the paper's, the cloud concatenates), the paper's aggregation at edges and cloud, ``merge``,
   ``merge-footprint`` and the owned aggregation (issue 17, the default) — overall, boundary,
   interior and per-region PSNR, Gaussians, host seconds per edge and at the cloud, what the owned
   fusion did;
3. **latency** of the owned fusion (``DIR/latency.json``, as ``radiant run`` writes it) and the
   cloud's share of the emulated end-to-end figure.

Writes ``DIR/hierarchy.json`` and ``DIR/hierarchy.md``, the load average at start and end beside
the times (other processes on the machine slow every figure in seconds down). The bench is the
experimenter: it reads training images only to score device models on their own views, after
the hierarchy has run; nothing it reads reaches a role.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from radiant._atomic import write_text_atomic

#: A test view is inside a device's footprint when at least this share of its own footprint is.
INSIDE = 0.9

#: An inside test view is *near* when its camera is within this many of the device's camera spacings
#: (the median distance from each of its cameras to the nearest other one) of one of the device's
#: cameras: it looks at the device's ground from the device's own flight lines, between its views.
#: The others (*far*) look at it from where the device has no camera (oblique views from tens of
#: metres away, or from the other heading), so they score what it never saw closely: an
#: extrapolation, which no device training setting can make up (docs/hierarchy.md, 2026-12-21).
NEAR_SPACINGS = 2.0


def near_views(device_centres: np.ndarray, views: dict[str, np.ndarray]) -> list[str]:
    """The names of ``views`` (name -> camera centre [3]) near the device whose cameras are at
    ``device_centres`` [N, 3] (see :data:`NEAR_SPACINGS`); none when it has fewer than two cameras."""
    c = np.asarray(device_centres, dtype=np.float64).reshape(-1, 3)
    if len(c) < 2:
        return []
    d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    reach = NEAR_SPACINGS * float(np.median(d.min(axis=1)))
    return [n for n, x in views.items() if float(np.linalg.norm(c - np.asarray(x, np.float64), axis=1).min()) <= reach]

VARIANTS: dict[str, tuple[str, str, str, bool]] = {
    # name: (edge mode, cloud mode, aggregation, epochs used at edge / cloud)
    "concatenation": ("aggregate", "aggregate", "paper", False),
    "edge-aggregation": ("aggregate", "aggregate", "paper", True),
    "paper-aggregation": ("aggregate", "aggregate", "paper", True),
    "merge": ("merge", "merge", "paper", False),
    "merge-footprint": ("merge-footprint", "merge-footprint", "owned", False),
    "owned": ("aggregate", "aggregate", "owned", True),
}


def _summary(m: dict, out: Any, edge_s: dict[str, float], cloud_s: float) -> dict:
    return {"psnr": m["overall"]["psnr"], "ssim": m["overall"]["ssim"], "boundary_psnr": m["boundary"]["psnr"],
            "interior_psnr": m["interior"]["psnr"], "n_boundary": m["boundary"]["n_views"],
            "regions": {r: v["psnr"] for r, v in m["regions"].items()}, "gaussians": int(m["gaussians"]),
            "edge_s": edge_s, "cloud_s": cloud_s,
            "edge_fusion": {e: r.fusion for e, r in out.edge_results.items() if r.fusion},
            "cloud_fusion": out.cloud.fusion, "views": {v["name"]: v["psnr"] for v in m["views"]}}


def device_breakdown(ex: Any, res: dict, central: Any) -> dict:
    """Each device model against the centralized one, inside its footprint and on its own views."""
    from radiant.aggregate.coverage import coverage_of, ground_frame
    from radiant.aggregate.regions import view_footprint
    from radiant.aggregate.retrain import AggregationPart
    from radiant.train import evaluate

    ev = ex.evaluator()
    parts = [AggregationPart(n, r.model, r.cameras) for n, r in res.items()]
    frame = ground_frame(parts, ex.up)
    test_fp = {c.name: view_footprint(c, frame.up, frame.height, frame.reach) for c in ev.cameras}
    cam_of = {c.name: c for c in ev.cameras}
    dev_views = {n: ev.evaluate(r.model)["views"] for n, r in res.items() if len(r.model)}
    cen_views = {v["name"]: v["psnr"] for v in ev.evaluate(central)["views"]} if central is not None else {}
    union_all = None
    out: dict[str, Any] = {}
    for part in parts:
        cov = coverage_of(part, frame)
        union_all = cov.union if union_all is None else union_all.union(cov.union)
        inside = [n for n, fp in test_fp.items() if fp.area > 0 and fp.intersection(cov.union).area >= INSIDE * fp.area]
        d: dict[str, Any] = {"images": len(part.cameras), "gaussians": len(part.model),
                             "area_m2": float(cov.union.area), "test_views_inside": inside}
        d["gaussians_per_image"] = len(part.model) / max(len(part.cameras), 1)
        d["gaussians_per_m2"] = len(part.model) / max(cov.union.area, 1e-9)
        near = near_views(np.array([c.center for c in part.cameras]).reshape(-1, 3),
                          {n: cam_of[n].center for n in inside})
        d["test_views_near"] = near
        if part.name in dev_views and inside:
            pv = {v["name"]: v["psnr"] for v in dev_views[part.name]}
            far = [n for n in inside if n not in near]
            for key, names in (("inside", inside), ("near", near), ("far", far)):
                if names:
                    d[f"{key}_psnr"] = float(np.mean([pv[n] for n in names]))
                    if cen_views:
                        d[f"{key}_psnr_centralized"] = float(np.mean([cen_views[n] for n in names]))
        if len(part.model):
            imgs = [ex.loader.load(c.name) for c in part.cameras]
            own = [ex.loader.camera(c.name) for c in part.cameras]
            d["own_views_psnr"] = evaluate(part.model, own, imgs, ev.background, ex.cfg.backend,
                                           with_lpips=False)["psnr"]
            if central is not None:
                d["own_views_psnr_centralized"] = evaluate(central, own, imgs, ev.background, ex.cfg.backend,
                                                           with_lpips=False)["psnr"]
        out[part.name] = d
    summary: dict[str, Any] = {"devices": out}
    if central is not None and union_all is not None:
        summary["centralized"] = {"gaussians": len(central), "area_m2": float(union_all.area),
                                  "gaussians_per_m2": len(central) / max(union_all.area, 1e-9),
                                  "test_psnr": float(np.mean(list(cen_views.values())))}
    return summary


def run(args: argparse.Namespace) -> dict:
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.config import RunConfig
    from radiant.runtime.executor import LocalExecutor

    load0 = os.getloadavg()
    t_all = time.perf_counter()
    scene = args.scene
    if scene is None:
        from radiant.bench.train import default_cache, synthetic_scene

        scene = synthetic_scene(default_cache())
    cfg = RunConfig(scene=Path(scene), system=resolve_system_path(args.system), out=Path(args.out),
                    steps_scaler=args.steps_scaler, step_rule=args.step_rule, steps_per_image=args.steps_per_image,
                    schedule=args.schedule, downscale=args.downscale, epochs=args.epochs, profile=args.profile,
                    num_threads=args.threads, with_lpips=False, progress=False, executor="local")

    def log(msg: str) -> None:
        print(f"[hierarchy] {msg}", file=sys.stderr, flush=True)

    ex = LocalExecutor(cfg, log)
    ex.setup()
    ex.plan()
    ex.write_plan(Path(args.out))
    t0 = time.perf_counter()
    ex.train_devices()
    devices_s = time.perf_counter() - t0
    result: dict[str, Any] = {"settings": {"scene": str(scene), "system": str(cfg.system),
                                           **ex.settings.device_settings(), "epochs_max": ex.settings.edge_epochs(),
                                           "profile": cfg.profile},
                              "devices_s": devices_s, "variants": {}}
    devices: dict[str, Any] = {}
    for i, name in enumerate(args.variants):
        edge_mode, cloud_mode, aggregation, with_epochs = VARIANTS[name]
        ex.cfg = replace(cfg, aggregation=aggregation)  # type: ignore[arg-type]
        e_ep = ex.settings.edge_epochs() if with_epochs else 0
        c_ep = ex.settings.cloud_epochs() if with_epochs and name != "edge-aggregation" else 0
        log(f"fusion {name}: edges {edge_mode} ({e_ep} epochs), cloud {cloud_mode} ({c_ep} epochs), {aggregation}")
        out = ex.fuse(edge_mode, cloud_mode, e_ep, c_ep)  # type: ignore[arg-type]
        devices = devices or dict(out.device_results)
        m = ex.evaluate(out.model)
        s = _summary(m, out, {e: r.aggregate_s for e, r in out.edge_results.items()}, out.cloud.aggregate_s)
        s["loadavg"] = list(os.getloadavg())
        result["variants"][name] = s
        log(f"{name}: {s['psnr']:.2f} dB (boundary {s['boundary_psnr'] or float('nan'):.2f}), "
            f"{s['gaussians']} Gaussians, edges {sum(s['edge_s'].values()):.1f} s, cloud {s['cloud_s']:.1f} s")
        if name == "owned":
            ex.timings["total_s"] = time.perf_counter() - t_all
            lat = ex.latency(out)
            write_text_atomic(Path(args.out) / "latency.json", json.dumps(lat, indent=1, default=str))
            result["latency"] = latency_summary(lat)
        if i == 0:  # the device breakdown as soon as the device results are at hand
            compare_devices(ex, args, devices, result)
        write(args, result, t_all, load0)  # after every fusion: a long bench keeps what it measured
    return result


def compare_devices(ex: Any, args: argparse.Namespace, devices: dict, result: dict) -> None:
    """The centralized model's figures and the device breakdown (into ``result``)."""
    from radiant.gaussians.ply import load_ply

    central = None
    if args.centralized:  # waited for: it may be training beside this bench
        ply, t_wait = Path(args.centralized), time.perf_counter()
        while not ply.is_file() and time.perf_counter() - t_wait < 1800:
            time.sleep(10)
        central = load_ply(ply)
    if central is not None:
        m = ex.evaluate(central)
        result["centralized"] = {"psnr": m["overall"]["psnr"], "boundary_psnr": m["boundary"]["psnr"],
                                 "interior_psnr": m["interior"]["psnr"], "gaussians": len(central),
                                 "regions": {r: v["psnr"] for r, v in m["regions"].items()},
                                 "views": {v["name"]: v["psnr"] for v in m["views"]}}
    if devices:
        result["breakdown"] = device_breakdown(ex, devices, central)


def latency_summary(lat: dict) -> dict:
    e2e = lat["end_to_end"]["emulated_s"]
    cloud = lat["cloud"]["stages"]["aggregate"]["emulated_s"]
    return {"end_to_end_emulated_s": e2e, "cloud_emulated_s": cloud, "cloud_share": cloud / e2e if e2e else None,
            "critical_path": lat["end_to_end"].get("critical_path"),
            "edges_emulated_s": {e: v["stages"]["aggregate"]["emulated_s"] for e, v in lat["edges"].items()},
            "devices_emulated_s": {d: v["total"]["emulated_s"] for d, v in lat["devices"].items()}}


def write(args: argparse.Namespace, result: dict, t_all: float, load0: tuple) -> None:
    result["wall_s"] = time.perf_counter() - t_all
    result["loadavg_start"], result["loadavg_end"] = list(load0), list(os.getloadavg())
    out = Path(args.out)
    write_text_atomic(out / "hierarchy.json", json.dumps(result, indent=1, default=str))
    write_text_atomic(out / "hierarchy.md", markdown(result))


def markdown(r: dict) -> str:
    def f(x: Any, nd: int = 2) -> str:
        return "—" if x is None else f"{x:.{nd}f}"

    L = [f"# Where the decibels go ({r['settings']['scene']})", "",
         f"Devices trained {r['devices_s']:.0f} s; the bench {r['wall_s']:.0f} s wall; load average "
         f"{r['loadavg_start'][0]:.1f} at start, {r['loadavg_end'][0]:.1f} at end.", "",
         "| fusion | PSNR | boundary | interior | Gaussians | edges s (sum) | cloud s | load after |",
         "|---|---|---|---|---|---|---|---|"]
    if "centralized" in r:
        c = r["centralized"]
        L.append(f"| centralized | {f(c['psnr'])} | {f(c['boundary_psnr'])} | {f(c['interior_psnr'])} | "
                 f"{c['gaussians']} | | | |")
    for n, v in r["variants"].items():
        L.append(f"| {n} | {f(v['psnr'])} | {f(v['boundary_psnr'])} | {f(v['interior_psnr'])} | {v['gaussians']} | "
                 f"{sum(v['edge_s'].values()):.1f} | {v['cloud_s']:.1f} | {v.get('loadavg', [None])[0]} |")
    rows = [*r["variants"].items(), *([("centralized", r["centralized"])] if "centralized" in r else [])]
    if rows:
        regions = list(rows[0][1]["regions"])
        L += ["", "| per region (PSNR) | " + " | ".join(regions) + " |", "|---|" + "---|" * len(regions)]
        L += [f"| {n} | " + " | ".join(f(v["regions"].get(g)) for g in regions) + " |" for n, v in rows]
    b = r.get("breakdown", {})
    if b:
        L += ["", "| device | images | Gaussians | per m² | own views | centralized there | inside views | inside PSNR "
              "| centralized there | near views | near PSNR | centralized there | far PSNR | centralized there |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for n, d in b["devices"].items():
            L.append(f"| {n} | {d['images']} | {d['gaussians']} | {f(d['gaussians_per_m2'], 1)} | "
                     f"{f(d.get('own_views_psnr'))} | {f(d.get('own_views_psnr_centralized'))} | "
                     f"{len(d['test_views_inside'])} | {f(d.get('inside_psnr'))} | {f(d.get('inside_psnr_centralized'))} | "
                     f"{len(d.get('test_views_near', []))} | {f(d.get('near_psnr'))} | "
                     f"{f(d.get('near_psnr_centralized'))} | {f(d.get('far_psnr'))} | {f(d.get('far_psnr_centralized'))} |")
        if "centralized" in b:
            c = b["centralized"]
            L.append(f"| centralized | | {c['gaussians']} | {f(c['gaussians_per_m2'], 1)} | | | | {f(c['test_psnr'])} | |")
    if "latency" in r:
        lat = r["latency"]
        L += ["", f"Owned fusion: emulated end to end {lat['end_to_end_emulated_s']:.1f} s, cloud "
                  f"{lat['cloud_emulated_s']:.1f} s ({100 * (lat['cloud_share'] or 0):.1f} %)."]
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m radiant.bench hierarchy", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=None, help="scene folder (default: the synthetic scene of bench train)")
    p.add_argument("--system", default="system2")
    p.add_argument("--out", required=True)
    p.add_argument("--centralized", default=None, metavar="PLY", help="the centralized model to compare with")
    p.add_argument("--steps-scaler", type=float, default=0.1)
    p.add_argument("--step-rule", choices=("fixed", "per_image"), default="fixed")
    p.add_argument("--steps-per-image", type=int, default=100)
    p.add_argument("--schedule", choices=("paper", "short"), default="short")
    p.add_argument("--downscale", type=float, default=1.0)
    p.add_argument("--epochs", type=int, default=None, help="aggregation epochs (the owned fusion: the most)")
    p.add_argument("--profile", default="assumed")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = p.parse_args(argv)
    print(markdown(run(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
