"""Manual check of ``initialize_points`` on a COLMAP scene: ``python -m radiant.sfm SCENE [options]``.

Reads the scene's cameras and poses with pycolmap (``sparse/0``), runs the device initialisation on
a subset of its images as a device would (poses known, its own images only), prints the result's
figures as JSON and compares the recovered points with the scene's own sparse points: the distance
from each recovered point to its nearest reference point, as a fraction of the reference cloud's
extent (diagonal of its 1st-99th percentile box).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial import cKDTree

from radiant._atomic import write_text_atomic
from radiant.data import Camera, load_scene
from radiant.sfm import MATCHERS, MATCHINGS, initialize_points


def _read_colmap(scene: Path) -> tuple[list[Camera], list[Path], np.ndarray]:
    """The scene's cameras (by name), their image files and its sparse points, through the one
    COLMAP reader (``radiant.data.load_scene``: checked model, pinhole cameras, images present)."""
    loaded = load_scene(scene, layout="colmap")
    paths = [loaded.image_dir / cam.name for cam in loaded.cameras]
    return loaded.cameras, paths, loaded.points.astype(np.float64)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m radiant.sfm", description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path, help="COLMAP scene folder (images/, sparse/0/)")
    parser.add_argument("--images", type=int, default=0, help="use this many images, evenly spaced by name (0: all)")
    parser.add_argument("--first", type=int, default=0, help="index of the first image of a consecutive run (with --consecutive)")
    parser.add_argument("--consecutive", action="store_true", help="take --images consecutive images instead of spread ones")
    parser.add_argument("--matcher", choices=MATCHERS, default="auto")
    parser.add_argument("--matching", choices=MATCHINGS, default="auto")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--min-points", type=int, default=100)
    parser.add_argument("--max-image-size", type=int, default=1600)
    parser.add_argument("--max-features", type=int, default=8192)
    parser.add_argument("--spatial-neighbors", type=int, default=20)
    parser.add_argument("--min-track-length", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    cameras, paths, reference = _read_colmap(args.scene)
    if args.images and args.images < len(cameras):
        if args.consecutive:
            chosen = list(range(args.first, min(args.first + args.images, len(cameras))))
        else:
            chosen = np.linspace(0, len(cameras) - 1, args.images).round().astype(int).tolist()
        cameras = [cameras[i] for i in chosen]
        paths = [paths[i] for i in chosen]
    images = [np.asarray(Image.open(p).convert("RGB")) for p in paths]
    result = initialize_points(
        cameras,
        images,
        matcher=args.matcher,
        matching=args.matching,
        min_points=args.min_points,
        num_threads=args.threads,
        max_image_size=args.max_image_size,
        max_features=args.max_features,
        spatial_neighbors=args.spatial_neighbors,
        min_track_length=args.min_track_length,
    )
    figures = {"scene": str(args.scene), "images": [c.name for c in cameras], **result.summary()}
    if reference.shape[0] and result.n_points:
        lo, hi = np.percentile(reference, [1.0, 99.0], axis=0)
        extent = float(np.linalg.norm(hi - lo))
        distance, _ = cKDTree(reference).query(result.points.astype(np.float64))
        figures["reference_points"] = int(reference.shape[0])
        figures["reference_extent"] = extent
        figures["nn_distance_median"] = float(np.median(distance))
        figures["nn_distance_median_rel"] = float(np.median(distance) / extent)
        figures["nn_distance_p90_rel"] = float(np.percentile(distance, 90) / extent)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json is not None:
        write_text_atomic(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
