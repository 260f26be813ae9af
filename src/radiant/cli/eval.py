"""``radiant eval``: PSNR, SSIM and LPIPS of a model on a scene's views, as JSON.

Renders are quantised to 8 bits before the metrics (``radiant.train.evaluate``), exactly as
``radiant render`` writes them, so metrics of the PNGs ``render`` writes equal these.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from radiant._text import counted

SPLITS = ("test", "train", "all")


def add_model_view_options(p: argparse.ArgumentParser, *, out_help: str, verb: str) -> None:
    """The options ``eval`` and ``render`` share: scene, model, output, which views, size, backend."""
    p.add_argument("--scene", required=True, type=Path, help="scene folder")
    p.add_argument("--model", required=True, type=Path, help="model .ply (3DGS layout)")
    p.add_argument("--out", required=True, type=Path, help=out_help)
    p.add_argument("--split", choices=SPLITS, default="test", help="which views (default: test)")
    p.add_argument("--downscale", type=float, default=1.0, metavar="F", help=f"{verb} at 1/F image size (default 1)")
    p.add_argument("--backend", default="auto", help="rasterizer backend: auto, native, torch, gsplat")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("eval", help="image metrics of a model on a scene's views",
                              description="PSNR, SSIM and LPIPS of a model rendered at a scene's cameras, on the "
                                          "background the scene's images were made with.")
    add_model_view_options(p, out_help="metrics JSON to write", verb="evaluate")
    p.add_argument("--no-lpips", action="store_true", help="skip LPIPS (reported as null)")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="CPU threads")
    p.set_defaults(func=run)


def split_cameras(scene: Any, split: str) -> list[Any]:
    """The scene's cameras of ``split`` (test, train or all); ValueError if there are none."""
    cams = {"test": scene.test_cameras, "train": scene.train_cameras, "all": scene.cameras}[split]
    if not cams:
        raise ValueError(f"{scene.root}: the scene has no {split} views")
    return list(cams)


def check_downscaled_size(cameras: list[Any], downscale: float) -> None:
    """ValueError naming ``--downscale`` where a view comes out smaller than SSIM's window (the
    loss and the metric need 11 x 11 pixels), not the metric's own message from deep inside."""
    from radiant.metrics.image import SSIM_WIN_SIZE

    small = min(cameras, key=lambda c: min(c.width, c.height))
    if min(small.width, small.height) < SSIM_WIN_SIZE:
        raise ValueError(f"--downscale {downscale:g}: {small.name} would be {small.width}x{small.height} pixels, "
                         f"smaller than SSIM's {SSIM_WIN_SIZE}x{SSIM_WIN_SIZE} window")


#: Below this share of its Gaussians in view of the scene's cameras, a model is said not to look
#: like the scene's (its own training put most of them where those cameras see them).
SEEN_SHARE = 0.2


def note_a_foreign_model(model: Any, scene: Any, model_path: Path) -> None:
    """Print a note where few of the model's Gaussians lie in view of any of the scene's cameras:
    a model of another scene is scored, or rendered, as any other (the fountain's model against
    herzjesu's views: 6.9 dB, and not a word)."""
    import sys

    import numpy as np

    means = model.means.detach().numpy().astype(np.float64)
    sample = means[np.random.default_rng(0).choice(len(means), min(len(means), 5000), replace=False)]
    seen = np.zeros(len(sample), dtype=bool)
    for cam in scene.cameras:
        seen |= cam.in_view(sample)[0]
    share = float(seen.mean()) if len(seen) else 1.0
    if share < SEEN_SHARE:
        print(f"note: {share:.0%} of {model_path}'s Gaussians lie in view of any camera of {scene.root}: "
              "is it this scene's model?", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from radiant._atomic import check_output, write_json_atomic
    from radiant._threads import threads_problem
    from radiant.data import ImageLoader, load_scene
    from radiant.gaussians.ply import load_ply
    from radiant.train import evaluate, set_threads

    if (why := threads_problem(args.threads)) is not None:
        raise ValueError(f"--threads {why}")
    check_output(args.out, "--out")
    set_threads(args.threads)
    scene = load_scene(args.scene)
    model = load_ply(args.model)
    if len(model) == 0:
        raise ValueError(f"{args.model}: the model has no Gaussians: nothing to evaluate")
    note_a_foreign_model(model, scene, args.model)
    loader = ImageLoader(scene, downscale=args.downscale)
    names = [c.name for c in split_cameras(scene, args.split)]
    cameras = [loader.camera(n) for n in names]
    check_downscaled_size(cameras, args.downscale)
    images = [loader.load(n) for n in names]
    metrics = evaluate(model, cameras, images, background=scene.background, backend=args.backend,
                       with_lpips=not args.no_lpips)
    result = {
        "scene": str(Path(args.scene).resolve()),  # absolute, as train's summary records them
        "model": str(Path(args.model).resolve()),
        "split": args.split,
        "downscale": args.downscale,
        "background": list(scene.background),
        "n_gaussians": len(model),
        "quantization": "renders rounded to 8 bits (round(clamp(x,0,1)*255)/255) before the metrics",
        **metrics,
    }
    write_json_atomic(args.out, result)
    lp = "n/a" if metrics["lpips"] is None else f"{metrics['lpips']:.4f}"
    print(f"{args.split}: {counted(metrics['n_views'], 'view')}  PSNR {metrics['psnr']:.3f} dB  SSIM {metrics['ssim']:.4f}  "
          f"LPIPS {lp}" + (f" ({metrics['lpips_reason']})" if metrics["lpips"] is None else "") + f"  -> {args.out}")
    return 0
