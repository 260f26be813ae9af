"""``python -m radiant.sfm SCENE``: reads a COLMAP scene through load_scene and compares with its points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image
from sfm_scenes import HALF_SIZE, plane_scene

from radiant.data.colmap import write_colmap_model
from radiant.sfm.__main__ import main


def test_manual_check_on_a_colmap_scene(tmp_path: Path, capsys) -> None:
    cameras, images, _ = plane_scene(n_views=4, width=96, height=72, seed=2)
    reference = np.random.default_rng(0).uniform(-HALF_SIZE, HALF_SIZE, (4000, 3))
    reference[:, 2] = 0.0  # the scene's own sparse points: on the plane
    write_colmap_model(tmp_path / "sparse" / "0", cameras, reference)
    (tmp_path / "images").mkdir()
    for cam, image in zip(cameras, images, strict=True):
        Image.fromarray(np.clip(np.rint(image * 255), 0, 255).astype(np.uint8)).save(tmp_path / "images" / cam.name)
    out = tmp_path / "figures.json"
    assert main([str(tmp_path), "--threads", "1", "--min-points", "10", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures == json.loads(capsys.readouterr().out)
    assert figures["images"] == sorted(c.name for c in cameras)
    assert figures["method"] == "sfm" and figures["n_points"] >= 10
    assert figures["reference_points"] == 4000
    # recovered points lie on the plane, so near the reference points (spacing ~0.13 units)
    assert figures["nn_distance_median"] < 0.15
