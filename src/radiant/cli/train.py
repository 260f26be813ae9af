"""``radiant train``: train one 3DGS model on a scene's images (a device's job, or the centralized baseline).

Every :class:`radiant.train.TrainConfig` field is an option (``--means-lr``, ``--densify-every``,
...; help text from the field docstrings). Writes the model as a standard 3DGS PLY and a JSON
summary beside it (``model.json`` for ``model.ply``): time per phase, Gaussian counts, model
bytes, steps, the configuration and the initialisation used.
"""

from __future__ import annotations

import argparse
import json
import time
import typing
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from radiant._atomic import write_json_atomic  # also used by eval and render
from radiant.cli._lists import names as name_list
from radiant.cli.eval import check_downscaled_size
from radiant.train.config import Background, TrainConfig, background_rgb, field_docs, parse_background

INIT_METHODS = ("sparse", "sfm", "random")  # radiant.train.job.INIT_KINDS (not imported: it pulls in torch)
RANDOM_POINTS = 10_000
"""--init random's points when --random-points is not given."""
SFM_MAX_SIZE = 1600
"""--init sfm's matching size when --sfm-max-size is not given (radiant.sfm.DEFAULT_MAX_IMAGE_SIZE, not
imported: radiant.sfm pulls in pycolmap)."""
# Options spelled differently from their TrainConfig field, or given by hand below.
_RENAMED = {"num_threads": "threads"}
_BY_HAND = {"iters", "steps_scaler"}




def parse_image_list(spec: str) -> list[str]:
    """``--images``: a file with one name per line (``#`` comments, blank lines skipped) or a comma list."""
    p = Path(spec)
    if p.is_file():
        names = [ln.strip() for ln in p.read_text().splitlines()]
        names = [n for n in names if n and not n.startswith("#")]
        if not names:
            raise ValueError(f"{p}: image list is empty")
        return names
    return name_list("--images", spec)


#: Where the command gives a field another default than the config class does.
_HELP = {
    "checkpoint_every": "save a checkpoint every N steps into --checkpoint-dir (default there: OUT.ckpt/); "
                        "0 (the default): none, or only at the end where --checkpoint-dir is given",
    "checkpoint_dir": "folder for checkpoint.npz (default, with --checkpoint-every: OUT.ckpt/ beside --out)",
}


def _add_config_options(p: argparse.ArgumentParser) -> None:
    """One option per TrainConfig field (default None = 'not given': the config default applies)."""
    docs = field_docs()
    hints = typing.get_type_hints(TrainConfig)
    defaults = TrainConfig()
    group = p.add_argument_group("training options (TrainConfig fields)")
    for f in fields(TrainConfig):
        if f.name in _BY_HAND:
            continue
        flag = "--" + _RENAMED.get(f.name, f.name).replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = _HELP.get(f.name) or f"{docs.get(f.name, '')} (default: {default})"
        hint = hints[f.name]
        if f.name == "background":
            group.add_argument(flag, dest=f.name, default=None, type=_background_option, metavar="black|white|random|R,G,B",
                               help=docs["background"] + " (default: the scene's background)")
        elif hint is bool:
            group.add_argument(flag, dest=f.name, default=None, action=argparse.BooleanOptionalAction, help=help_text)
        elif hint is int or hint == (int | None):
            group.add_argument(flag, dest=f.name, default=None, type=int, metavar="N", help=help_text)
        elif hint is float or hint == (float | None):
            group.add_argument(flag, dest=f.name, default=None, type=float, metavar="X", help=help_text)
        else:
            group.add_argument(flag, dest=f.name, default=None, type=str, help=help_text)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "train", help="train one 3DGS model on a scene's images",
        description="Train one 3DGS model (L1 + D-SSIM, adaptive density control) and write it as a PLY "
                    "with a JSON summary beside it.")
    p.add_argument("--scene", required=True, type=Path, help="scene folder (COLMAP, transforms.json or Mega-NeRF)")
    p.add_argument("--out", required=True, type=Path, help="output model (.ply); the summary goes to the same name .json")
    p.add_argument("--images", default=None,
                   help="train on these images: a file with one name per line or a comma list (default: the scene's train split)")
    steps = p.add_mutually_exclusive_group()
    steps.add_argument("--iters", type=int, default=None, metavar="N",
                       help="total optimisation steps, schedule unscaled (default: 20000 x steps scaler)")
    steps.add_argument("--steps-scaler", type=float, default=None, metavar="S",
                       help="scale the step count and the whole schedule (0.35 = 7000 steps; default 1)")
    p.add_argument("--init", choices=INIT_METHODS, default=None,
                   help="initial points: the scene's sparse points, SfM on the selected images (radiant.sfm), or "
                        "random points in the camera frusta (default: sparse)")
    p.add_argument("--random-points", type=int, default=None, metavar="N", help=f"points for --init random (default {RANDOM_POINTS})")
    p.add_argument("--resume", type=Path, default=None, metavar="CKPT",
                   help="continue the run saved in this checkpoint (file or folder); options are taken from it")
    p.add_argument("--downscale", type=float, default=1.0, metavar="F", help="load images at 1/F size (default 1)")
    p.add_argument("--sfm-max-size", type=int, default=None, metavar="PX",
                   help="--init sfm: match features on the images at up to PX pixels on the long side, never above "
                        f"the original, whatever --downscale trains at (default {SFM_MAX_SIZE})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_config_options(p)
    p.set_defaults(func=run)


def _background_option(text: str) -> Background:
    """``parse_background`` for argparse: its own message, not "invalid parse_background value"."""
    try:
        return parse_background(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _config_from_args(args: argparse.Namespace, scene_background: tuple[float, float, float]) -> TrainConfig:
    given: dict[str, Any] = {}
    for f in fields(TrainConfig):
        v = getattr(args, f.name, None)
        if v is not None:
            given[f.name] = v
    if "background" not in given:
        given["background"] = tuple(float(x) for x in scene_background)
    if args.out is not None and given.get("checkpoint_every") and not given.get("checkpoint_dir"):
        given["checkpoint_dir"] = str(args.out.with_suffix(".ckpt"))
    return TrainConfig(**given)


def _resume_config(args: argparse.Namespace, ckpt: dict[str, Any], resumed: Path) -> TrainConfig:
    """The checkpoint's configuration; options given now must agree with it, except runtime-only ones.
    Its checkpoints go on in the folder of the one resumed where that is the run's own
    ``checkpoint.npz`` (it continues it), else beside ``--out`` (a copy is a branch: the run it
    was copied from keeps its own), unless ``--checkpoint-dir`` says where."""
    from radiant.train.checkpoint import FILENAME
    from radiant.train.config import RUNTIME_ONLY_FIELDS

    saved = TrainConfig.from_dict(json.loads(ckpt["config"]))
    conflicts = []
    for f in fields(TrainConfig):
        v = getattr(args, f.name, None)
        if v is None:
            continue
        if f.name in RUNTIME_ONLY_FIELDS:
            setattr(saved, f.name, v)
        elif not _same_setting(f.name, v, getattr(saved, f.name)):
            conflicts.append(f"{f.name}={v!r} (checkpoint: {getattr(saved, f.name)!r})")
    if conflicts:
        raise ValueError(f"{args.resume}: options conflict with the checkpointed run: {', '.join(conflicts)}")
    if args.checkpoint_dir is None:
        own = resumed.name == FILENAME
        saved.checkpoint_dir = str(resumed.parent if own else args.out.with_suffix(".ckpt"))
    return saved


def _same_setting(name: str, given: Any, saved: Any) -> bool:
    """``given == saved``, colours compared as colours (``black`` is ``0,0,0``)."""
    if name == "background":  # (random is None on both sides: equal)
        return background_rgb(given) == background_rgb(saved)
    return bool(given == saved)


def _refuse_a_foreign_checkpoint(config: TrainConfig, resumed: Path | None) -> None:
    """ValueError where this run would write its checkpoints over another run's (the same command
    again without ``--resume`` replaced a checkpoint at step 2,000 with its own at step 600)."""
    from radiant.train.checkpoint import FILENAME

    if config.checkpoint_dir is None:
        return
    target = Path(config.checkpoint_dir) / FILENAME
    if not target.exists() or (resumed is not None and target.resolve() == resumed.resolve()):
        return
    step = "" if (at := _checkpoint_step(target)) is None else f" (step {at:,})"
    how = f"--resume {target} continues it" if resumed is None else "this run resumes another checkpoint"
    raise ValueError(f"{target}: a checkpoint of an earlier run is there{step}; {how}; to start again, remove it "
                     "or give another --checkpoint-dir")


def _checkpoint_step(path: Path) -> int | None:
    """The step of the checkpoint at ``path``, or None where it is no readable checkpoint."""
    from radiant.train import CheckpointError, load_checkpoint

    try:
        return int(load_checkpoint(path)["step"])
    except CheckpointError:
        return None


def interrupted_train_hint(args: argparse.Namespace) -> str:
    """What an interrupted ``radiant train`` leaves: the checkpoint it wrote, by path and step, or none."""
    from radiant.train.checkpoint import FILENAME

    folders = [Path(args.checkpoint_dir)] if args.checkpoint_dir else []
    if args.resume is not None:
        resumed = Path(args.resume)
        folders.append(resumed if resumed.is_dir() else resumed.parent)
    folders.append(args.out.with_suffix(".ckpt"))
    written = sorted((p for f in folders if (p := f / FILENAME).is_file()), key=lambda p: p.stat().st_mtime)
    for path in reversed(written):  # the newest: the one this run wrote last
        if (step := _checkpoint_step(path)) is not None:
            return f"; --resume {path} continues from its step {step:,} (the same options, or none)"
    return "; no checkpoint was written (--checkpoint-every N keeps one every N steps)"


def run(args: argparse.Namespace) -> int:
    from radiant._atomic import check_output
    from radiant.data import ImageLoader, load_scene
    from radiant.gaussians.ply import save_ply
    from radiant.sfm import sfm_downscale
    from radiant.train import load_checkpoint, scene_extent_of, set_threads, train_from_images
    from radiant.train.checkpoint import FILENAME

    t_start = time.perf_counter()
    if args.out.suffix.lower() != ".ply":
        raise ValueError(f"--out {args.out}: the model is written as a .ply file")
    check_output(args.out, "--out")
    scene = load_scene(args.scene)
    if args.images is not None and not args.images.strip():
        raise ValueError("--images: an empty list (leave the option out to train on the scene's training split)")
    names = parse_image_list(args.images) if args.images else [c.name for c in scene.train_cameras]
    if not names:
        raise ValueError(f"{args.scene}: no training images (the scene's train split is empty)")
    unknown = [n for n in names if n not in set(scene.names)]
    if unknown:
        raise ValueError(f"--images names {len(unknown)} image(s) not in the scene {args.scene}: {unknown[:5]}")
    if len(set(names)) != len(names):
        raise ValueError("--images lists an image more than once")

    resumed: Path | None = None
    if args.resume is not None:
        given = [f"--{o}" for o, v in (("init", args.init), ("random-points", args.random_points),
                                       ("sfm-max-size", args.sfm_max_size)) if v is not None]
        if given:
            raise ValueError(f"{' and '.join(given)}: a resumed run's model comes from its checkpoint {args.resume}, "
                             "not from an initialisation")
        ckpt = load_checkpoint(args.resume)
        resumed = Path(args.resume) / FILENAME if Path(args.resume).is_dir() else Path(args.resume)
        config = _resume_config(args, ckpt, resumed)
        print(f"resuming {resumed} at step {int(ckpt['step']):,} of {config.schedule().total:,}; "
              f"checkpoints to {config.checkpoint_dir}")
    else:
        args.init = args.init or "sparse"
        if args.random_points is not None and args.init != "random":
            raise ValueError(f"--random-points: the points of --init random (this run: --init {args.init})")
        if args.sfm_max_size is not None and args.init != "sfm":
            raise ValueError(f"--sfm-max-size: the image size of --init sfm's matching (this run: --init {args.init})")
        config = _config_from_args(args, scene.background)
        if args.init == "sparse" and len(scene.points) == 0:
            raise ValueError(f"{scene.root}: the scene has no sparse points; use --init sfm or --init random")
        if args.init == "random" and args.random_points is not None and args.random_points <= 0:
            raise ValueError(f"--random-points must be positive, got {args.random_points}")
    _refuse_a_foreign_checkpoint(config, resumed)
    random_points = RANDOM_POINTS if args.random_points is None else args.random_points
    sfm_max_size = SFM_MAX_SIZE if args.sfm_max_size is None else args.sfm_max_size
    set_threads(config.num_threads)

    loader = ImageLoader(scene, downscale=args.downscale)
    cameras = [loader.camera(n) for n in names]
    check_downscaled_size(cameras, args.downscale)
    images = [loader.load(n) for n in names]
    sfm_cameras = sfm_images = None
    if args.init == "sfm" and resumed is None:  # SfM at the resolution it needs, not the training one
        sfm_ds = sfm_downscale([scene.camera(n) for n in names], sfm_max_size)
        if abs(sfm_ds - args.downscale) > 1e-9:
            sfm_loader = ImageLoader(scene, downscale=sfm_ds, memory_cache_bytes=0)
            sfm_cameras = [sfm_loader.camera(n) for n in names]
            sfm_images = [sfm_loader.load_uint8(n) for n in names]
    t_loaded = time.perf_counter()

    # one camera has no spread to measure: fall back to the scene's size
    extent = scene_extent_of(cameras) if len(cameras) >= 2 else scene.extent()
    job = train_from_images(
        cameras, images, config, init=args.init or "sparse", points=scene.points, colors=scene.point_colors,
        sfm_options={"seed": config.seed, "num_threads": args.num_threads, "max_image_size": sfm_max_size},
        init_cameras=sfm_cameras, init_images=sfm_images, random_points=random_points,
        scene_extent=extent, progress=not args.no_progress, resume=args.resume)
    t_trained = time.perf_counter()
    result = job.result
    if result is None:
        raise ValueError(f"{args.scene}: nothing to train: {job.message}")
    t_init = t_loaded + job.init_s
    init_info: dict[str, Any] = {"method": job.init_method, "n_points": job.n_points}
    if job.init_method not in ("sparse", "checkpoint"):
        init_info["message"] = job.init_message
    if job.init_result is not None:
        init_info["sfm_seconds"] = job.init_result.seconds
        init_info["verified_pairs"] = job.init_result.n_verified_pairs
        sfm_view = (sfm_cameras or cameras)[0]
        init_info["sfm_image_size"] = [sfm_view.width, sfm_view.height]

    if len(job.model) == 0:  # every Gaussian pruned: a model file of nothing is no result
        raise ValueError(f"training ended with no Gaussians (densification pruned every one: prune_opa "
                         f"{config.prune_opa}, prune_scale3d {config.prune_scale3d}); {args.out} not written")
    out = save_ply(job.model, args.out)
    t_saved = time.perf_counter()
    last = result.history[-50:]
    sizes = sorted({(c.width, c.height) for c in cameras})
    summary = {
        "model": str(out),
        "scene": str(args.scene),
        "images": len(cameras),
        "image_names": names,
        "downscale": args.downscale,
        # one size, or null and every size where the scene's images differ
        "image_size": [cameras[0].width, cameras[0].height] if len(sizes) == 1 else None,
        "image_sizes": [list(wh) for wh in sizes],
        "init": init_info,
        "phases": {"load": t_loaded - t_start, "init": t_init - t_loaded,
                   "train": t_trained - t_init, "save": t_saved - t_trained},
        "train_seconds_total": result.seconds,
        "total_seconds": t_saved - t_start,
        "steps": result.steps,
        "steps_per_s": (result.steps - (result.stats["resumed_from_step"] or 0)) / max(t_trained - t_init, 1e-9),
        "initial_gaussians": result.stats["initial_gaussians"],
        "final_gaussians": len(job.model),
        "model_bytes": int(out.stat().st_size),
        "param_bytes": job.model.nbytes(),
        "train_psnr_last50": float(np.mean([h["psnr"] for h in last])) if last else None,
        "train_loss_last50": float(np.mean([h["loss"] for h in last])) if last else None,
        "densification": result.stats["densification_totals"],
        "scene_extent": extent,
        "resumed_from_step": result.stats["resumed_from_step"],
        "config": config.to_dict(),
    }
    json_path = args.out.with_suffix(".json")
    write_json_atomic(json_path, summary)
    start = result.stats["resumed_from_step"] or 0
    ran = f"{result.steps - start:,} steps in {t_trained - t_init:.1f} s" + (
        f" (resumed at step {start:,}; {result.steps:,} in {result.seconds:.1f} s in all)" if resumed is not None else "")
    print(f"wrote {out} ({len(job.model):,} Gaussians, {summary['model_bytes']:,} bytes) and {json_path}; {ran}")
    return 0
