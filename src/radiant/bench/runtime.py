"""Benchmark: the same run through the Ray executor and the local one.

    python -m radiant.bench runtime [--scene DIR] [--system system2] [--repeats 1] [--json]
                                    [--steps-per-image N] [--steps-scaler S] [--downscale D] [--epochs E]

On the default synthetic scene (made in a cache folder when no scene is given) with the demo's
sizes unless given (and the system file's assumed profile, so both plan alike and neither pays a calibration),
runs ``radiant run`` once with ``--executor local`` and once with ``--executor ray`` per repeat
(alternating, in fresh run folders), and prints each one's wall time, global test PSNR and
the Ray/local ratio, plus Ray's own overheads measured in the same session: starting the local
instance, creating an actor, and one actor call carrying a message of a given size (median of
many). Figures are host wall times on this machine; the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from radiant.experiments.demo import DEMO_CAMERAS, add_size_options


def _scene(path: str | None) -> Path:
    if path is not None:
        return Path(path)
    from radiant.data.synth import make_synthetic_scene

    root = Path(tempfile.gettempdir()) / "radiant-bench-runtime-scene"
    if not (root / "sparse" / "0").exists():
        make_synthetic_scene(root, seed=0, cameras=DEMO_CAMERAS, progress=False)
    return root


def _run(scene: Path, system: str, executor: str, out: Path, sizes: argparse.Namespace) -> dict[str, Any]:
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.config import RunConfig
    from radiant.runtime.executor import make_executor

    cfg = RunConfig(scene=scene, system=resolve_system_path(system), out=out, step_rule="per_image",
                    steps_per_image=sizes.steps_per_image, steps_scaler=sizes.steps_scaler,
                    epochs=sizes.epochs, downscale=sizes.downscale, schedule="short", progress=False,
                    with_lpips=False, executor=executor, profile="assumed")  # type: ignore[arg-type]
    t0 = time.perf_counter()
    ex = make_executor(cfg, log=lambda m: None)
    try:
        res = ex.run()
    finally:
        ex.runner.shutdown()
    wall = time.perf_counter() - t0
    return {"executor": executor, "wall_s": wall, "psnr": res["metrics"]["overall"]["psnr"],
            "emulated_s": res["latency"]["end_to_end"]["emulated_s"], "load": os.getloadavg()}


def _ray_overheads(calls: int = 50) -> dict[str, float]:
    """Ray's start-up, actor creation, and per-message round trip (small and 1 MB payloads)."""
    import ray

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=os.cpu_count() or 1, _node_ip_address="127.0.0.1", include_dashboard=False,
             log_to_driver=False)  # its own instance, as radiant run's (runtime.ray_runner)
    init_s = time.perf_counter() - t0

    @ray.remote(num_cpus=0)
    class Echo:
        def call(self, data: bytes) -> int:
            return len(data)

    t0 = time.perf_counter()
    a = Echo.remote()  # type: ignore[attr-defined]
    ray.get(a.call.remote(b""))
    actor_s = time.perf_counter() - t0
    out = {"ray_init_s": init_s, "actor_start_s": actor_s}
    for label, size in (("call_small_ms", 64), ("call_1mb_ms", 1 << 20)):
        payload = os.urandom(size)
        times = []
        for _ in range(calls):
            t = time.perf_counter()
            ray.get(a.call.remote(payload))
            times.append((time.perf_counter() - t) * 1000)
        out[label] = statistics.median(times)
    ray.shutdown()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m radiant.bench runtime", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="scene folder (default: the demo's synthetic scene, cached)")
    ap.add_argument("--system", default="system2")
    ap.add_argument("--repeats", type=int, default=1)
    add_size_options(ap)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only
    scene = _scene(args.scene)
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="radiant-bench-runtime-") as tmp:
        for i in range(args.repeats):
            for executor in ("local", "ray") if i % 2 == 0 else ("ray", "local"):
                r = _run(scene, args.system, executor, Path(tmp) / f"{executor}-{i}", args)
                runs.append(r)
                print(f"{executor:5s} run {i}: {r['wall_s']:.1f} s wall, PSNR {r['psnr']:.2f} dB, "
                      f"emulated {r['emulated_s']:.1f} s, load {r['load'][0]:.2f}", file=sys.stderr)
    overheads = _ray_overheads()
    wall = {e: [r["wall_s"] for r in runs if r["executor"] == e] for e in ("local", "ray")}
    psnr = {e: [r["psnr"] for r in runs if r["executor"] == e] for e in ("local", "ray")}
    doc = {
        "scene": str(scene), "system": args.system, "steps_scaler": args.steps_scaler,
        "downscale": args.downscale, "epochs": args.epochs, "runs": runs, "ray_overheads": overheads,
        "median_wall_s": {e: statistics.median(v) for e, v in wall.items()},
        "min_wall_s": {e: min(v) for e, v in wall.items()},
        "ray_over_local": statistics.median(wall["ray"]) / statistics.median(wall["local"]),
        "psnr_difference_db": abs(statistics.median(psnr["ray"]) - statistics.median(psnr["local"])),
    }
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(f"local: median {doc['median_wall_s']['local']:.1f} s (min {doc['min_wall_s']['local']:.1f} s)")
        print(f"ray:   median {doc['median_wall_s']['ray']:.1f} s (min {doc['min_wall_s']['ray']:.1f} s)")
        print(f"ray / local wall time: {doc['ray_over_local']:.2f} (target <= 0.9); "
              f"PSNR difference {doc['psnr_difference_db']:.3f} dB (target <= 0.1)")
        o = overheads
        print(f"ray overheads: init {o['ray_init_s']:.1f} s, actor start {o['actor_start_s']:.2f} s, "
              f"call {o['call_small_ms']:.2f} ms (64 B), {o['call_1mb_ms']:.2f} ms (1 MiB)")
    return 0
