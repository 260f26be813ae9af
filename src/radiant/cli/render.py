"""``radiant render``: images of a model at a scene's cameras, one PNG per view.

Each file is named as the scene's image with the suffix ``.png`` (``a/b.jpg`` -> ``a/b.png``) and
holds ``round(clamp(x, 0, 1) * 255)`` of the float render (the same bytes ``radiant eval``
scores). ``render.json`` in the output folder lists the files.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from radiant._atomic import atomic_path
from radiant._text import counted
from radiant.cli.eval import add_model_view_options, note_a_foreign_model

if TYPE_CHECKING:
    from radiant.data import Scene


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("render", help="render a model at a scene's cameras (PNG per view)",
                              description="Render a model at a scene's cameras and write one PNG per view.")
    add_model_view_options(p, out_help="output folder", verb="render")
    p.add_argument("--background", default="0,0,0", metavar="R,G,B",
                   help="background colour in [0,1] (default 0,0,0, black; 'scene' = the scene's background)")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="CPU threads")
    p.set_defaults(func=run)


def png_name(image_name: str) -> str:
    """Output file name of the render of scene image ``image_name``."""
    return str(Path(image_name).with_suffix(".png"))


def _write_png_atomic(path: Path, pixels: Any) -> None:
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(pixels, mode="RGB").save(tmp, format="PNG")


def check_not_the_scene_images(out: Path, scene: Scene) -> None:
    """ValueError where ``out`` (resolved) is the scene folder itself, or its image folder or its
    COLMAP model folder (``sparse/``) or inside them: the renders would replace the scene's own
    PNGs (which ``radiant eval`` would then score at inf dB) or mix with its files. A new folder
    inside the scene (``SCENE/renders``) is fine."""
    root = Path(scene.root).resolve()
    if out == root:
        raise ValueError(f"--out {out}: is the scene folder itself; the renders would mix with the scene's "
                         "files: choose another folder (SCENE/renders is fine)")
    for folder, what in ((Path(scene.image_dir).resolve(), "image folder"), (root / "sparse", "COLMAP model folder")):
        if out == folder or folder in out.parents:
            raise ValueError(f"--out {out}: is the scene's {what} {folder}{'' if out == folder else ' or inside it'}; "
                             "the renders would overwrite or mix with the scene's own files: choose another folder")


def _earlier_renders(out: Path, root: Path) -> set[str]:
    """The PNGs the folder's render.json lists (an earlier render into it), inside the folder."""
    import json

    try:
        views = json.loads((out / "render.json").read_text())["views"]
        files = {str(v["file"]) for v in views}
    except (OSError, ValueError, KeyError, TypeError):
        return set()  # none, or not ours: nothing of it is removed
    return {f for f in files if f.endswith(".png") and root in (out / f).resolve().parents}


def run(args: argparse.Namespace) -> int:
    from radiant._atomic import check_output, write_json_atomic
    from radiant._threads import threads_problem
    from radiant.cli.eval import split_cameras
    from radiant.data import ImageLoader, load_scene
    from radiant.gaussians.ply import load_ply
    from radiant.train import iter_renders, set_threads, to_uint8
    from radiant.train.config import background_rgb

    if (why := threads_problem(args.threads)) is not None:
        raise ValueError(f"--threads {why}")
    check_output(args.out, "--out", folder=True)
    set_threads(args.threads)
    scene = load_scene(args.scene)
    if args.background.strip().lower() == "scene":
        background = tuple(scene.background)
    else:
        rgb = background_rgb(args.background)
        if rgb is None:
            raise ValueError("--background: render needs a fixed colour (black, white or r,g,b)")
        background = rgb
    model = load_ply(args.model)
    if len(model) == 0:
        raise ValueError(f"{args.model}: the model has no Gaussians: nothing to render")
    note_a_foreign_model(model, scene, args.model)
    loader = ImageLoader(scene, downscale=args.downscale)
    cameras = [loader.camera(c.name) for c in split_cameras(scene, args.split)]
    outputs = []
    root = args.out.resolve()
    check_not_the_scene_images(root, scene)
    for cam, img in iter_renders(model, cameras, background=background, backend=args.backend):
        rel = png_name(cam.name)
        path = (args.out / rel).resolve()
        if root not in path.parents:
            raise ValueError(f"image name {cam.name!r} would be written outside {args.out}")
        _write_png_atomic(path, to_uint8(img))
        outputs.append({"name": cam.name, "file": rel, "width": cam.width, "height": cam.height})
    stale = _earlier_renders(args.out, root) - {o["file"] for o in outputs}
    write_json_atomic(args.out / "render.json", {
        "scene": str(Path(args.scene).resolve()), "model": str(Path(args.model).resolve()), "split": args.split,
        "downscale": args.downscale, "background": list(background), "n_gaussians": len(model), "views": outputs})
    for rel in sorted(stale):  # an earlier render's PNGs this one did not replace (another split)
        (args.out / rel).unlink(missing_ok=True)
    print(f"wrote {counted(len(outputs), 'render')} to {args.out}"
          + (f" (removed {counted(len(stale), 'render')} of the earlier render.json's)" if stale else ""))
    return 0
