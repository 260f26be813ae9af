"""The one COLMAP writer: cameras, points, and points' tracks from per-image observations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest
from data_scenes import aerial_cameras, scene_points

from radiant.data.colmap import write_colmap_model


def _observations(n_images: int, n_points: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per image: random keypoints (pixel centres at +0.5) and the points they see (distinct, in
    random order; the last image sees nothing)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_images):
        k = 0 if i == n_images - 1 else int(rng.integers(1, n_points))
        ids = rng.choice(n_points, size=k, replace=False)
        out.append((rng.uniform(0.0, 30.0, (k, 2)), ids))
    return out


@pytest.mark.parametrize("binary", [False, True])
def test_tracks_round_trip(tmp_path: Path, binary: bool) -> None:
    cams = aerial_cameras(5)[::-1]  # not in name order: image ids still follow the names
    pts, cols = scene_points(20)
    obs = _observations(len(cams), len(pts))
    model = write_colmap_model(tmp_path / "sparse" / "0", cams, pts, cols, observations=obs, binary=binary)
    assert sorted(p.name for p in model.iterdir()) == sorted(
        f"{f}.{'bin' if binary else 'txt'}" for f in ("cameras", "frames", "images", "points3D", "rigs")
    )
    assert [p.name for p in tmp_path.joinpath("sparse").iterdir()] == ["0"]  # no temporary folder left

    rec = pycolmap.Reconstruction(str(model))
    images = {im.name: im for im in rec.images.values()}
    assert [images[n].image_id for n in sorted(images)] == [1, 2, 3, 4, 5]
    point_of = {}  # (pycolmap point id) -> our point index, through the coordinates
    for pid, p in rec.points3D.items():
        match = np.nonzero(np.all(np.abs(pts.astype(np.float64) - p.xyz) < 1e-9, axis=1))[0]
        assert len(match) == 1
        point_of[pid] = int(match[0])
        np.testing.assert_array_equal(p.color, cols[match[0]])
    assert sorted(point_of.values()) == list(range(len(pts)))
    for cam, (xy, ids) in zip(cams, obs, strict=True):
        image = images[cam.name]
        np.testing.assert_allclose([p2.xy for p2 in image.points2D] or np.zeros((0, 2)), xy, rtol=0, atol=1e-12)
        assert [point_of[p2.point3D_id] for p2 in image.points2D] == ids.tolist()
    # every track element points back at a keypoint that sees that point
    n_elements = 0
    for pid, p in rec.points3D.items():
        for el in p.track.elements:
            image = rec.images[el.image_id]
            assert image.points2D[el.point2D_idx].point3D_id == pid
            n_elements += 1
    assert n_elements == sum(len(ids) for _, ids in obs)


def test_bad_observations_write_nothing(tmp_path: Path) -> None:
    cams = aerial_cameras(3)
    pts, cols = scene_points(10)
    model = tmp_path / "sparse" / "0"
    write_colmap_model(model, cams, pts, cols)
    before = {p.name: p.read_bytes() for p in model.iterdir()}
    bad_index = _observations(3, 10)
    bad_index[0] = (np.zeros((1, 2)), np.array([10]))
    with pytest.raises(ValueError, match=r"image 'img_000\.png' observes a point index outside \[0, 10\)"):
        write_colmap_model(model, cams, pts, cols, observations=bad_index)
    with pytest.raises(ValueError, match="3 cameras but 2 observation lists"):
        write_colmap_model(model, cams, pts, cols, observations=bad_index[:2])
    with pytest.raises(ValueError, match="10 points but 9 colours"):
        write_colmap_model(model, cams, pts, cols[:9])
    # the model written first is untouched and nothing else appeared beside it
    assert {p.name: p.read_bytes() for p in model.iterdir()} == before
    assert [p.name for p in model.parent.iterdir()] == ["0"]
