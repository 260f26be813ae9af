"""Device training settings against held-out views (issue 17): ``python -m radiant.bench devices --out DIR
--name NAME [--devices A,B] [--set FIELD=VALUE ...]``.

Plans the system as ``radiant run`` does (kept in ``DIR/plan.json``, reused by later calls), then
trains each named device as the Device role does — its own SfM points from its own images (kept
per device in ``DIR/init``, so every setting starts from the same points), the run's TrainConfig
for its image count, then the ``--set`` overrides — and scores it on the held-out test views whose
ground footprint lies at least ``INSIDE`` inside its cameras' coverage (ground plane at the
median height of the scene's sparse points), split into *near* views (taken between the device's
own cameras, :func:`radiant.bench.hierarchy.near_views`) and *far* ones, and on its own training
views; with ``--centralized PLY`` the centralized model on the same views. Writes
``DIR/NAME/DEVICE.json``; prints the table of every result in ``DIR``.

Two diagnostics that are not device settings: ``--extra-near M`` also gives the device every other
training image taken within M m of one of its own (overlapping tasks), ``--init scene`` starts
it from the scene's own sparse points inside its coverage instead of its SfM (for the synthetic
scene these are samples of the true surface: an upper bound on what a better initialisation buys).
The bench is the experimenter: it reads the test images to score, after training.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from radiant._atomic import write_json_atomic
from radiant.bench.hierarchy import INSIDE, near_views


def _run_config(args: argparse.Namespace, scene: Path) -> Any:
    from radiant.plan.system import resolve_system_path
    from radiant.runtime.config import RunConfig

    return RunConfig(scene=scene, system=resolve_system_path(args.system), out=Path(args.out) / "run",
                     steps_scaler=args.steps_scaler, step_rule=args.step_rule, steps_per_image=args.steps_per_image,
                     schedule=args.schedule, downscale=args.downscale, profile="assumed", num_threads=args.threads,
                     with_lpips=False, progress=False, executor="local")


def plan(args: argparse.Namespace) -> dict:
    """The devices' tasks and TrainConfigs, as ``radiant run`` plans them (cached in ``DIR/plan.json``)."""
    path = Path(args.out) / "plan.json"
    if path.is_file():
        return dict(json.loads(path.read_text()))
    from radiant.runtime.executor import LocalExecutor

    scene = args.scene
    if scene is None:
        from radiant.bench.train import default_cache, synthetic_scene

        scene = synthetic_scene(default_cache())
    ex = LocalExecutor(_run_config(args, Path(scene)), lambda m: print(f"[devices] {m}", file=sys.stderr, flush=True))
    ex.setup()
    ex.plan()
    out: dict[str, Any] = {"scene": str(scene), "system": str(ex.cfg.system),
                           "settings": ex.settings.device_settings(), "devices": {}}
    for name, task in ex.tasks.items():
        out["devices"][name] = {"edge": task.edge, "cameras": list(task.camera_names),
                                "train": ex.settings.train_config(len(task.cameras)).to_dict(),
                                "sfm": ex.settings.sfm_options()}
    write_json_atomic(path, out)  # a later call reuses it: never half a file
    return out


def train_one(args: argparse.Namespace, p: dict, dev: str, overrides: dict[str, Any]) -> dict:
    """Train device ``dev`` with ``overrides`` and score it (the record written to ``DIR/NAME/DEV.json``)."""
    import shapely

    from radiant.aggregate.coverage import REACH_PER_HEIGHT, normalize_up
    from radiant.aggregate.regions import view_footprint
    from radiant.data import load_scene
    from radiant.data.images import ImageLoader
    from radiant.runtime import store
    from radiant.runtime.messages import DeviceTask
    from radiant.runtime.roles import Device, DeviceConfig
    from radiant.sfm.result import InitResult
    from radiant.train import TrainConfig, evaluate

    scene = load_scene(p["scene"])
    loader = ImageLoader(scene, args.downscale)
    bg = tuple(float(x) for x in scene.background)
    up = normalize_up(np.asarray(scene.up, np.float64))
    height = float(np.median(np.asarray(scene.points, np.float64) @ up)) if len(scene.points) else 0.0
    d = p["devices"][dev]
    tc = TrainConfig.from_dict({**d["train"], "num_threads": args.threads, **overrides})
    cams = tuple(scene.camera(n) for n in d["cameras"])
    if args.extra_near > 0:
        centres = np.array([c.center for c in cams])
        cams += tuple(c for c in scene.train_cameras if c.name not in d["cameras"]
                      and float(np.linalg.norm(centres - c.center, axis=1).min()) <= args.extra_near)
    reach = REACH_PER_HEIGHT * max(max(float(c.center @ up) - height for c in cams), 1.0)

    def coverage(cs: Any) -> Any:
        return shapely.union_all([view_footprint(c, up, height, reach) for c in cs])

    init_path = Path(args.out) / "init" / f"{dev}-{len(cams)}.npz"
    pts = np.asarray(scene.points, np.float64)
    keep = shapely.contains_xy(coverage(cams), pts[:, 0], pts[:, 1]) if args.init == "scene" else None

    def scene_points(cameras: Any, images: Any, **kw: Any) -> InitResult:  # noqa: ARG001
        return InitResult(points=pts[keep].astype(np.float32), colors=np.asarray(scene.point_colors)[keep]
                          .astype(np.uint8), seconds=0.0, method="sfm", message="the scene's sparse points")

    initializer = scene_points if keep is not None else store.cached_initializer(init_path, None)

    device = Device(DeviceConfig(dev, d["edge"], Path(scene.image_dir), tc, args.downscale, bg,  # type: ignore[arg-type]
                                 d["sfm"]), initializer=initializer)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = device.run(DeviceTask(dev, d["edge"], cams))
    host_s = time.perf_counter() - t0
    planned = coverage(scene.camera(n) for n in d["cameras"])  # the same views for every setting
    test = [loader.camera(c.name) for c in scene.test_cameras]
    inside = []
    for c in test:
        fp = view_footprint(c, up, height, reach)
        if fp.area > 0 and fp.intersection(planned).area >= INSIDE * fp.area:
            inside.append(c.name)
    near = near_views(np.array([scene.camera(n).center for n in d["cameras"]]),
                      {n: loader.camera(n).center for n in inside})
    rec: dict[str, Any] = {"name": args.name, "device": dev, "overrides": overrides, "init": args.init,
                           "extra_near_m": args.extra_near, "images": len(cams), "steps": res.steps,
                           "gaussians": len(res.model), "sfm_points": res.n_points, "train_s": res.train_s,
                           "host_s": host_s, "threads": args.threads, "loadavg_start": load0,
                           "loadavg_end": os.getloadavg()[0], "inside": inside, "near": near}
    central = None
    if args.centralized:
        from radiant.gaussians.ply import load_ply

        central = load_ply(Path(args.centralized))
    if inside and len(res.model):
        cc = [loader.camera(n) for n in inside]
        imgs = [loader.load(n) for n in inside]
        rec["views"] = {v["name"]: v["psnr"] for v in evaluate(res.model, cc, imgs, bg, with_lpips=False)["views"]}
        if central is not None:
            rec["views_centralized"] = {v["name"]: v["psnr"]
                                        for v in evaluate(central, cc, imgs, bg, with_lpips=False)["views"]}
    if len(res.model):
        own = [loader.camera(c.name) for c in cams]
        rec["own_psnr"] = evaluate(res.model, own, [loader.load(c.name) for c in own], bg, with_lpips=False)["psnr"]
    return rec


def _mean(views: dict[str, float] | None, names: list[str]) -> float | None:
    return float(np.mean([views[n] for n in names])) if views and names else None


def table(out: Path) -> str:
    """Markdown: every result under ``out``, one row per setting and device."""
    def f(x: float | None) -> str:
        return "—" if x is None else f"{x:.2f}"

    rows = ["| setting | device | images | Gaussians | inside: device (near / far) | centralized (near / far) "
            "| own views | train s | load |", "|---|---|---|---|---|---|---|---|---|"]
    for path in sorted(out.glob("*/*.json")):
        r = json.loads(path.read_text())
        far = [n for n in r["inside"] if n not in r["near"]]
        cells = []
        for key in ("views", "views_centralized"):
            v = r.get(key)
            cells.append(f"{f(_mean(v, r['inside']))} ({f(_mean(v, r['near']))} / {f(_mean(v, far))})")
        rows.append(f"| {r['name']} | {r['device']} | {r['images']} | {r['gaussians']} | {cells[0]} | {cells[1]} | "
                    f"{f(r.get('own_psnr'))} | {r['train_s']:.0f} | {r['loadavg_start']:.1f} |")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m radiant.bench devices", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="results folder (the plan and the SfM points are kept there)")
    p.add_argument("--name", default=None, help="the setting's name (default: base, or the --set list)")
    p.add_argument("--devices", default=None, help="comma-separated device names (default: every device)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="TrainConfig override")
    p.add_argument("--init", choices=("sfm", "scene"), default="sfm")
    p.add_argument("--extra-near", type=float, default=0.0, metavar="M")
    p.add_argument("--centralized", default=None, metavar="PLY")
    p.add_argument("--scene", default=None, help="scene folder (default: the synthetic scene of bench train)")
    p.add_argument("--system", default="system2")
    p.add_argument("--steps-scaler", type=float, default=0.1)
    p.add_argument("--step-rule", choices=("fixed", "per_image"), default="fixed")
    p.add_argument("--steps-per-image", type=int, default=100)
    p.add_argument("--schedule", choices=("paper", "short"), default="short")
    p.add_argument("--downscale", type=float, default=1.0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--table", action="store_true", help="only print the table of the results in --out")
    args = p.parse_args(argv)
    out = Path(args.out)
    if not args.table:
        from radiant.bench.train import parse_overrides
        from radiant.train import set_threads

        overrides = parse_overrides(args.set)
        args.name = args.name or ("base" if not args.set else ",".join(args.set))
        set_threads(args.threads)
        pl = plan(args)
        for dev in (args.devices.split(",") if args.devices else list(pl["devices"])):
            path = out / args.name / f"{dev}.json"
            if path.is_file():
                continue
            rec = train_one(args, pl, dev, overrides)
            write_json_atomic(path, rec)  # a rerun skips a device whose file exists
            print(f"[devices] {args.name} {dev}: {rec['images']} images, {rec['gaussians']} Gaussians, inside "
                  f"{_mean(rec.get('views'), rec['inside'])} dB, train {rec['train_s']:.0f} s", file=sys.stderr,
                  flush=True)
    print(table(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
