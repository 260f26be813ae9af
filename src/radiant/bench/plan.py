"""Planning benchmark: ARP/RTP timings at scale and Radiant vs Even on the paper's systems.

Run as ``python -m radiant.bench plan`` (or ``python -m radiant.bench.plan``). Prints

* wall-clock time of ``make_plan`` for 100,000 cameras / 16 edges / 64 devices and
  1,000,000 cameras / 64 edges / 512 devices (random cameras and edges, heterogeneous
  classes) — targets 2 s and 30 s on the reference 2-core machine;
* iterations, final imbalance and predicted latency of Radiant and Even with
  ``systems/system1.yaml`` and ``system2.yaml`` on a ~200-camera lawn-mower grid.

Figures are measured each run; nothing here is a test.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from radiant.plan import load_system, make_plan, parse_system
from radiant.plan.system import SHIPPED_SYSTEMS, resolve_system_path


def lawnmower_grid(n_side: int = 14, extent: float = 100.0) -> npt.NDArray[np.float64]:
    """``n_side``² camera ground positions on a boustrophedon grid centred at the origin."""
    xs = np.linspace(-extent / 2, extent / 2, n_side)
    rows = []
    for r, y in enumerate(np.linspace(-extent / 2, extent / 2, n_side)):
        row = xs if r % 2 == 0 else xs[::-1]
        rows.append(np.stack([row, np.full(n_side, y)], axis=1))
    return np.concatenate(rows, axis=0)


#: Relative speeds and caps of the benchmark's device mix (the classes of systems/*.yaml).
_BENCH_CLASSES = {"rtx4090": 1.0, "rtx3090ti": 0.55, "v100": 0.42, "rtx2080ti": 0.36}


def synthetic_system(n_edges: int, n_devices: int, n_cameras: int, seed: int) -> dict[str, Any]:
    """A random heterogeneous system document whose caps hold ``n_cameras`` with 2x room."""
    rng = np.random.default_rng(seed)
    cap = int(np.ceil(2.0 * n_cameras / n_devices))
    classes: dict[str, Any] = {
        "rtx4090": {
            "train_s": [60.0, 9.0, 0.01],
            "init_s": [10.0, 0.6, 0.002],
            "model_bytes": [2.0e6, 1.5e6],
            "max_images": cap,
        }
    }
    for name, speed in _BENCH_CLASSES.items():
        if name != "rtx4090":
            classes[name] = {"derive": "rtx4090", "speed": speed}
    names = list(_BENCH_CLASSES)
    per_edge = np.full(n_edges, n_devices // n_edges)
    per_edge[: n_devices % n_edges] += 1
    edges = []
    for m in range(n_edges):
        devices = [
            {
                "name": f"e{m}-d{j}",
                "class": names[int(rng.integers(len(names)))],
                "uplink": float(rng.uniform(3.75e6, 10e6)),
            }
            for j in range(per_edge[m])
        ]
        edges.append(
            {
                "name": f"e{m}",
                "position_frac": [float(v) for v in rng.uniform(0.05, 0.95, 2)],
                "uplink": 12.5e6,
                "aggregate_s": [20.0, 1.2],
                "devices": devices,
            }
        )
    return {
        "arp": {"step": "auto", "threshold": 0.05, "max_iterations": 3000},
        "cloud": {"fusion": "aggregate", "epochs": 10},
        "classes": classes,
        "edges": edges,
    }


def bench_scale(n_cameras: int, n_edges: int, n_devices: int, seed: int, repeats: int = 3) -> dict[str, Any]:
    """The plan of ``n_cameras`` random cameras over a synthetic system, made ``repeats`` times (the
    same plan each time): the median and minimum of its wall and CPU seconds (``seconds`` and
    ``cpu_seconds`` are the medians)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-500.0, 500.0, size=(n_cameras, 2))
    system = parse_system(synthetic_system(n_edges, n_devices, n_cameras, seed), "<bench>")
    walls, cpus = [], []
    for _ in range(max(1, repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = make_plan(xy, system, "radiant", seed=seed)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {
        "cameras": n_cameras,
        "edges": n_edges,
        "devices": n_devices,
        "repeats": len(walls),
        "seconds": float(np.median(walls)),
        "min_seconds": float(min(walls)),
        "cpu_seconds": float(np.median(cpus)),
        "min_cpu_seconds": float(min(cpus)),
        "iterations": plan.iterations,
        "converged": plan.converged,
        "start_imbalance": plan.imbalance[0],
        "final_imbalance": plan.final_imbalance,
    }


def survey_centres() -> npt.NDArray[np.float64] | None:
    """Ground positions of the synthetic aerial scene's 200 default camera centres, if the
    scene generator (radiant.data.synth) is installed; poses only, nothing is rendered."""
    try:
        from radiant.data.synth import plan_survey
    except ImportError:
        return None
    survey = plan_survey(200, 160, 120, extent=50.0)
    return np.array([-c.viewmat[:3, :3].T @ c.viewmat[:3, 3] for c in survey.cameras])[:, :2]


def bench_systems() -> list[dict[str, Any]]:
    layouts: list[tuple[str, npt.NDArray[np.float64]]] = [("lawn-mower grid 14x14", lawnmower_grid())]
    survey = survey_centres()
    if survey is not None:
        layouts.append(("synthetic survey (radiant.data.synth, 200 cameras)", survey))
    return [r for label, xy in layouts for r in _bench_systems_on(label, xy)]


def _bench_systems_on(label: str, xy: npt.NDArray[np.float64]) -> list[dict[str, Any]]:
    out = []
    for name in SHIPPED_SYSTEMS:
        system = load_system(resolve_system_path(name))
        radiant = make_plan(xy, system, "radiant")
        even = make_plan(xy, system, "even")
        out.append(
            {
                "system": f"{name}.yaml",
                "layout": label,
                "cameras": int(xy.shape[0]),
                "iterations": radiant.iterations,
                "converged": radiant.converged,
                "start_imbalance": radiant.imbalance[0],
                "final_imbalance": radiant.final_imbalance,
                "even_imbalance": even.final_imbalance,
                "radiant_latency_s": radiant.predicted_latency,
                "even_latency_s": even.predicted_latency,
                "reduction": 1.0 - radiant.predicted_latency / even.predicted_latency,
            }
        )
    return out


def _finite(obj: Any) -> Any:
    """JSON has no infinity: an infeasible start's imbalance becomes null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m radiant.bench plan", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the 1M-camera case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    results: dict[str, Any] = {"systems": bench_systems(), "scale": []}
    for r in results["systems"]:
        print(
            f"{r['system']} on {r['layout']}: {r['cameras']} cameras, ARP {r['iterations']} iterations, imbalance "
            f"{r['start_imbalance']:.1%} -> {r['final_imbalance']:.1%} (even {r['even_imbalance']:.1%}); "
            f"predicted latency radiant {r['radiant_latency_s']:.1f} s, even {r['even_latency_s']:.1f} s "
            f"({r['reduction']:.1%} lower)"
        )
    cases = [(100_000, 16, 64, 2.0)] + ([] if args.quick else [(1_000_000, 64, 512, 30.0)])
    for n, m, d, target in cases:
        r = bench_scale(n, m, d, args.seed, repeats=1 if args.quick else 3)
        r["target_s"] = target
        results["scale"].append(r)
        print(
            f"scale: {n:,} cameras, {m} edges, {d} devices: {r['seconds']:.2f} s wall median (min "
            f"{r['min_seconds']:.2f}) of {r['repeats']} runs, {r['cpu_seconds']:.2f} s CPU (target {target:g} s), "
            f"{r['iterations']} iterations, imbalance {r['start_imbalance']:.1%} -> {r['final_imbalance']:.1%}"
            f"{'' if r['converged'] else ' (not converged)'}"
        )
    if args.json:
        from radiant.plan import write_json_atomic

        write_json_atomic(args.json, _finite(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
