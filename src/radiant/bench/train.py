"""Trainer benchmark: ``python -m radiant.bench train [--steps-scaler S ...] [--scene DIR] [--json]``.

Trains one model per steps scaler (default 0.35 and 1.0: 7,000 and 20,000 steps) on all train
views of a scene from its sparse points (``--init sparse``, the centralized baseline), then
evaluates the test views. Default scene: the synthetic aerial scene at its default size
(``radiant.data.synth.make_synthetic_scene``, generated once into a cache folder).

Each run is its own subprocess, so its peak memory (``ru_maxrss``) is its own. Reported per run:
test PSNR / SSIM / LPIPS, train wall time, steps/s, total wall time, Gaussian counts, peak RSS,
and the host's load average at start and end and the share of CPU time the hypervisor stole
(`radiant.bench.host`; other processes on the machine slow a run down;
the figures are wall-clock, not CPU time).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from radiant._atomic import atomic_directory
from radiant.bench.host import CpuTimes, cpu_times, steal_share

if TYPE_CHECKING:
    import numpy as np

    from radiant.data import Camera

#: The benchmark's densification on the default synthetic scene (AbsGS; see docs/train.md): applied
#: when no ``--scene`` is given, under any ``--set`` of the same fields.
SYNTH_PRESET: dict[str, Any] = {"absgrad": True, "grow_grad2d": 0.004}

#: Issue 16: the 7,000-step run on the default synthetic scene at today's quality in half the time.
TARGET_PSNR_7K = 28.4
TARGET_SECONDS_7K = 200.0


def default_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "radiant" / "bench-train"


def synthetic_scene(cache: Path) -> Path:
    """The default synthetic aerial scene, generated into ``cache`` on first use (and again when
    it was made by another generator version; the old one is replaced only once the new one is whole)."""
    from radiant.data.synth import GENERATOR_VERSION, make_synthetic_scene

    root = cache / "synth-default"
    meta = root / "scene.json"
    current = meta.is_file() and json.loads(meta.read_text()).get("generator_version") == GENERATOR_VERSION
    if not current or not (root / "sparse" / "0").is_dir():
        with atomic_directory(root) as tmp:
            make_synthetic_scene(tmp)
    return root


@dataclass
class BenchViews:
    """What a benchmark run trains on and is scored on: a scene's views, loaded (float32 images in
    [0, 1]), its sparse points and its background."""

    train_cameras: list[Camera]
    train_images: list[np.ndarray]
    test_cameras: list[Camera]
    test_images: list[np.ndarray]
    points: np.ndarray
    colors: np.ndarray
    background: tuple[float, float, float]


def load_views(scene_dir: Path, downscale: float) -> BenchViews:
    """The train and test views of ``scene_dir`` at 1/``downscale`` size, with its sparse points."""
    from radiant.data import ImageLoader, load_scene

    scene = load_scene(scene_dir)
    loader = ImageLoader(scene, downscale=downscale)
    train_cams = [loader.camera(c.name) for c in scene.train_cameras]
    test_cams = [loader.camera(c.name) for c in scene.test_cameras]
    if len(scene.points) == 0:
        raise ValueError(f"{scene_dir}: the scene has no sparse points to start from")
    return BenchViews(train_cams, [loader.load(c.name) for c in train_cams], test_cams,
                      [loader.load(c.name) for c in test_cams], scene.points, scene.point_colors,
                      tuple(float(v) for v in scene.background))  # type: ignore[arg-type]


@dataclass(frozen=True)
class HostStart:
    """Where a record's timings start: the host's load average and CPU counters, and the wall clock."""

    loadavg: float
    cpu: CpuTimes | None
    wall: float

    @classmethod
    def now(cls) -> HostStart:
        return cls(os.getloadavg()[0], cpu_times(), time.perf_counter())


def run_case(
    scene_dir: Path,
    steps_scaler: float,
    downscale: float,
    threads: int | None,
    out_dir: Path | None,
    progress_every: int,
    overrides: dict[str, Any],
) -> dict[str, Any]:
    """Load ``scene_dir``, train and evaluate once in this process; the result record (its load, wall
    time and the host's figures span the scene's loading too)."""
    started = HostStart.now()
    views = load_views(scene_dir, downscale)
    return {"scene": str(scene_dir),
            **train_and_score(views, steps_scaler, threads, out_dir, progress_every, overrides, started)}


def train_and_score(
    views: BenchViews,
    steps_scaler: float,
    threads: int | None,
    out_dir: Path | None,
    progress_every: int,
    overrides: dict[str, Any],
    started: HostStart | None = None,
) -> dict[str, Any]:
    """Train on ``views``' training views from its sparse points and evaluate its test views, in
    this process; the result record, its timings from ``started`` (default: now, the configuration)
    to the scores."""
    import torch

    from radiant.train import TrainConfig, evaluate, set_threads, train_from_images

    started = started or HostStart.now()
    t0 = started.wall
    config = TrainConfig(steps_scaler=steps_scaler, num_threads=threads, background=views.background, **overrides)
    set_threads(threads)
    t_loaded = time.perf_counter()

    def report(rec: dict[str, Any]) -> None:
        if progress_every and (rec["step"] + 1) % progress_every == 0:
            print(
                f"  step {rec['step'] + 1}/{rec['total']}  loss {rec['loss_avg']:.4f}  psnr {rec['psnr_avg']:.2f}  "
                f"N {rec['n_gaussians']}  {rec['steps_per_s']:.2f} steps/s",
                file=sys.stderr,
                flush=True,
            )

    on_gpu = config.backend == "gsplat"
    if on_gpu:
        torch.cuda.reset_peak_memory_stats()
    job = train_from_images(views.train_cameras, views.train_images, config, init="sparse", points=views.points,
                            colors=views.colors, progress=report)
    if job.result is None:
        raise ValueError(f"nothing to train: {job.message}")
    res = job.result
    t_trained = time.perf_counter()
    # scored on this host's CPU kernel whatever trained it: the same renderer for every backend's model
    metrics = evaluate(res.model, views.test_cameras, views.test_images, background=views.background)
    t_eval = time.perf_counter()
    if out_dir is not None:
        from radiant.gaussians.ply import save_ply

        out_dir.mkdir(parents=True, exist_ok=True)
        save_ply(res.model, out_dir / f"model-{res.steps}.ply")
    last = res.history[-100:]
    cam = views.train_cameras[0]
    return {
        "steps_scaler": steps_scaler,
        "steps": res.steps,
        "backend": config.backend,
        "image_size": [cam.width, cam.height],
        "train_views": len(views.train_cameras),
        "test_views": len(views.test_cameras),
        "threads": threads if threads is not None else torch.get_num_threads(),
        "test_psnr": metrics["psnr"],
        "test_ssim": metrics["ssim"],
        "test_lpips": metrics["lpips"],
        "lpips_reason": metrics["lpips_reason"],
        "train_psnr_last100": sum(h["psnr"] for h in last) / len(last),
        "train_seconds": res.seconds,
        "steps_per_s": res.steps / max(res.seconds, 1e-9),
        "load_seconds": t_loaded - t0,
        "eval_seconds": t_eval - t_trained,
        "wall_seconds": t_eval - t0,
        "initial_gaussians": job.n_points,
        "final_gaussians": len(res.model),
        "densification": res.stats["densification_totals"],
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "gpu_peak_mib": torch.cuda.max_memory_allocated() / 2**20 if on_gpu else None,
        "loadavg_start": started.loadavg,
        "loadavg_end": os.getloadavg()[0],
        "steal_share": steal_share(started.cpu, cpu_times()),
        "overrides": overrides,
    }


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``--set FIELD=VALUE`` items as TrainConfig keyword arguments: numbers and lists as JSON,
    true / false / null (any case, or None) as such, anything else as the string."""
    from dataclasses import fields

    from radiant.train import TrainConfig

    kinds = {f.name: f.type for f in fields(TrainConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        if key not in kinds or not value:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE with a TrainConfig field")
        word = value.lower()
        if word in ("true", "false", "null", "none"):
            out[key] = {"true": True, "false": False}.get(word)
        else:
            out[key] = json.loads(value) if value[:1] in "0123456789-[" else value
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m radiant.bench train", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--steps-scaler",
        type=float,
        action="append",
        default=None,
        metavar="S",
        help="steps scaler of a run (repeatable; default 0.35 and 1.0)",
    )
    p.add_argument(
        "--scene", type=Path, default=None, help="scene folder (default: the synthetic aerial scene)"
    )
    p.add_argument("--downscale", type=float, default=1.0, metavar="F", help="train at 1/F image size")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="CPU threads (default: all)")
    p.add_argument("--cache", type=Path, default=None, help="where the synthetic scene is generated")
    p.add_argument("--out", type=Path, default=None, help="also write each run's model PLY here")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a TrainConfig field (e.g. grow_grad2d=0.0004); repeatable",
    )
    p.add_argument(
        "--progress-every", type=int, default=500, metavar="N", help="progress line every N steps (0: none)"
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument(
        "--case", action="store_true", help=argparse.SUPPRESS
    )  # internal: one run, in this process
    args = p.parse_args(argv)
    overrides = parse_overrides(args.set)
    scalers = args.steps_scaler or [0.35, 1.0]

    if args.case:
        rec = run_case(
            args.scene, scalers[0], args.downscale, args.threads, args.out, args.progress_every, overrides
        )
        print(json.dumps(rec))
        return 0

    scene = args.scene if args.scene is not None else synthetic_scene(args.cache or default_cache())
    set_items = list(args.set)
    if args.scene is None:
        preset = {k: v for k, v in SYNTH_PRESET.items() if k not in overrides}
        set_items = [f"{k}={json.dumps(v)}" for k, v in preset.items()] + set_items
        if preset:
            print(f"[bench train] default scene: benchmark preset {preset}", file=sys.stderr, flush=True)
    results = []
    for s in scalers:
        cmd = [
            sys.executable,
            "-m",
            "radiant.bench",
            "train",
            "--case",
            "--scene",
            str(scene),
            "--steps-scaler",
            str(s),
            "--downscale",
            str(args.downscale),
            "--progress-every",
            str(args.progress_every),
        ]
        if args.threads is not None:
            cmd += ["--threads", str(args.threads)]
        if args.out is not None:
            cmd += ["--out", str(args.out)]
        for item in set_items:
            cmd += ["--set", item]
        print(f"[bench train] {scene.name}: steps scaler {s} ...", file=sys.stderr, flush=True)
        # (the run inherits this process's environment, so its OpenMP waiting: radiant's short spin
        # unless the user chose one)
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False)
        if proc.returncode != 0:
            print(f"[bench train] run with steps scaler {s} failed (exit {proc.returncode})", file=sys.stderr)
            return proc.returncode
        rec = json.loads(proc.stdout.strip().splitlines()[-1])
        results.append(rec)
        if not args.json:
            lp = "n/a" if rec["test_lpips"] is None else f"{rec['test_lpips']:.4f}"
            steal = "" if rec["steal_share"] is None else f"  steal {100 * rec['steal_share']:.1f} %"
            print(
                f"{rec['steps']:>6} steps  {rec['image_size'][0]}x{rec['image_size'][1]}  "
                f"{rec['train_views']} train / {rec['test_views']} test views  "
                f"test PSNR {rec['test_psnr']:.2f} dB  SSIM {rec['test_ssim']:.4f}  LPIPS {lp}  "
                f"train {rec['train_seconds']:.1f} s ({rec['steps_per_s']:.2f} steps/s)  "
                f"wall {rec['wall_seconds']:.1f} s  N {rec['initial_gaussians']}->{rec['final_gaussians']}  "
                f"peak RSS {rec['peak_rss_mib']:.0f} MiB  load {rec['loadavg_start']:.1f}->{rec['loadavg_end']:.1f}"
                f"{steal}",
                flush=True,
            )
            if rec["steps"] == 7000:
                ok = rec["test_psnr"] >= TARGET_PSNR_7K and rec["train_seconds"] <= TARGET_SECONDS_7K
                print(
                    f"        target (PSNR >= {TARGET_PSNR_7K} dB in <= {TARGET_SECONDS_7K:.0f} s): "
                    f"{'met' if ok else 'NOT met'}",
                    flush=True,
                )
    if args.json:
        print(json.dumps({"benchmark": "train", "scene": str(scene), "runs": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
