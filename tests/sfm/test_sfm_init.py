"""Device SfM initialisation on a synthetic textured plane: points on the surface, right colours."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import pytest
from sfm_scenes import HALF_SIZE, plane_scene, project, sample_texture

from radiant.data import Camera
from radiant.sfm import EXHAUSTIVE_MAX_IMAGES, InitResult, choose_matcher, initialize_points

SCENE_SIZE = 2 * HALF_SIZE


@pytest.fixture(scope="module")
def scene() -> tuple[list[Camera], list[np.ndarray], np.ndarray]:
    return plane_scene(n_views=8, width=128, height=96, seed=0)


@pytest.fixture(scope="module")
def sfm_result(scene) -> InitResult:
    cameras, images, _ = scene
    return initialize_points(cameras, images, num_threads=2, seed=0)


def test_points_lie_on_the_plane(sfm_result: InitResult) -> None:
    r = sfm_result
    assert r.method == "sfm", r.message
    assert r.n_points >= 100
    assert r.points.dtype == np.float32 and r.points.shape == (r.n_points, 3)
    assert r.colors.dtype == np.uint8 and r.colors.shape == (r.n_points, 3)
    distance = np.abs(r.points[:, 2])  # distance to the plane z = 0
    assert np.median(distance) < 0.0025 * SCENE_SIZE
    assert np.percentile(distance, 90) < 0.01 * SCENE_SIZE
    assert np.all(np.abs(r.points[:, :2]) < HALF_SIZE + 0.5)


def test_points_project_onto_their_own_colour(scene, sfm_result: InitResult) -> None:
    cameras, images, texture = scene
    r = sfm_result
    # Against the ground truth: the texture colour under the point.
    truth = sample_texture(texture, r.points[:, :2].astype(np.float64))
    error_truth = np.abs(r.colors / 255.0 - truth).max(axis=1)
    assert np.median(error_truth) < 0.03
    # Against the images: the pixel each point projects to, in every camera that sees it.
    errors = []
    for cam, image in zip(cameras, images, strict=True):
        uv, z = project(cam, r.points)
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        pixel = image[uv[inside, 1].astype(int), uv[inside, 0].astype(int)]
        errors.append(np.abs(r.colors[inside] / 255.0 - pixel).max(axis=1))
    assert np.median(np.concatenate(errors)) < 0.1
    # A shuffled assignment of colours is far worse: the check can fail.
    shuffled = np.random.default_rng(0).permutation(r.colors)
    assert np.median(np.abs(shuffled / 255.0 - truth).max(axis=1)) > 2 * np.median(error_truth)


def test_result_figures(sfm_result: InitResult) -> None:
    r = sfm_result
    assert r.n_images == 8 and r.matcher == "exhaustive"
    assert r.matching == "colmap" and "tried" not in r.message  # auto: no guided retry when COLMAP suffices
    assert r.n_features > r.n_points > 0 and r.n_matches > 0 and r.n_verified_pairs > 0
    assert r.n_triangulated >= r.n_sfm_points == r.n_points and r.n_fallback_points == 0
    assert r.seconds > 0 and sum(r.stage_seconds.values()) <= r.seconds
    assert set(r.stage_seconds) == {"write", "extract", "match", "triangulate", "filter"}
    assert r.depth_range is None
    summary = r.summary()
    assert summary["n_points"] == r.n_points and summary["method"] == "sfm"


def test_private_temp_folder_is_removed(scene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cameras, images, _ = scene
    temp_root = tmp_path / "tmp"
    temp_root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp_root))
    made: list[str] = []
    real = tempfile.mkdtemp

    def recorded(*a, **k):  # type: ignore[no-untyped-def]
        made.append(real(*a, **k))
        return made[-1]

    monkeypatch.setattr(tempfile, "mkdtemp", recorded)
    r = initialize_points(cameras[:3], images[:3], num_threads=2, min_points=10)
    assert r.method == "sfm"
    assert len(made) == 1 and Path(made[0]).parent == temp_root  # its folder was made there ...
    assert not Path(made[0]).exists() and list(temp_root.iterdir()) == []  # ... and removed


def test_workdir_is_kept_and_must_be_empty(scene, tmp_path: Path) -> None:
    cameras, images, _ = scene
    workdir = tmp_path / "work"
    r = initialize_points(cameras[:3], images[:3], workdir=workdir, num_threads=2, min_points=10)
    assert r.method == "sfm"
    assert (workdir / "database.db").is_file()
    assert sorted(p.name for p in (workdir / "images").iterdir()) == ["000000.png", "000001.png", "000002.png"]
    # The triangulated model kept the given poses and intrinsics exactly (no pose adjustment).
    import pycolmap

    model = pycolmap.Reconstruction(str(workdir / "sparse-colmap"))
    assert model.num_reg_images() == 3 and model.num_points3D() >= r.n_points
    for image in model.images.values():
        cam = cameras[int(image.name[:6])]
        np.testing.assert_allclose(image.cam_from_world().matrix(), cam.viewmat[:3, :4], atol=1e-12)
        fx, fy, cx, cy = model.cameras[image.camera_id].params
        assert (fx, fy, cx, cy) == (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2])
    with pytest.raises(ValueError, match="must be an empty folder"):
        initialize_points(cameras[:3], images[:3], workdir=workdir)


@pytest.mark.parametrize("matcher", ["spatial", "sequential"])
def test_other_matchers_triangulate_the_plane(scene, matcher: str) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras, images, matcher=matcher, num_threads=2)
    assert r.method == "sfm" and r.matcher == matcher
    assert np.median(np.abs(r.points[:, 2])) < 0.0025 * SCENE_SIZE


def test_spatial_matcher_pairs_only_near_cameras(scene, sfm_result: InitResult) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras, images, matcher="spatial", spatial_neighbors=2, num_threads=2)
    assert r.method == "sfm"
    # 8 cameras on a ring, 2 nearest each: at most 8 distinct pairs instead of all 28.
    assert 0 < r.n_verified_pairs <= 8 < sfm_result.n_verified_pairs == 28


def test_auto_matcher_rule() -> None:
    assert choose_matcher("auto", 2) == "exhaustive"
    assert choose_matcher("auto", EXHAUSTIVE_MAX_IMAGES) == "exhaustive"
    assert choose_matcher("auto", EXHAUSTIVE_MAX_IMAGES + 1) == "spatial"
    assert choose_matcher("sequential", 3) == "sequential"
    with pytest.raises(ValueError, match="matcher must be one of"):
        choose_matcher("vocabtree", 3)


def test_max_points_caps_with_a_random_subset(scene, sfm_result: InitResult) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras, images, num_threads=2, max_points=50)
    assert r.method == "sfm" and r.n_points == 50
    full = {tuple(p) for p in sfm_result.points.round(4)}
    assert sum(tuple(p) in full for p in r.points.round(4)) >= 45  # a subset of the same triangulation


def test_single_thread_runs_repeat(scene) -> None:
    cameras, images, _ = scene
    a = initialize_points(cameras[:4], images[:4], num_threads=1, seed=3)
    b = initialize_points(cameras[:4], images[:4], num_threads=1, seed=3)
    assert a.method == b.method == "sfm"
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.colors, b.colors)


def test_uint8_and_float_images_agree(scene) -> None:
    cameras, images, _ = scene
    as_uint8 = [np.clip(np.rint(im * 255), 0, 255).astype(np.uint8) for im in images[:3]]
    as_float = [im.astype(np.float32) / 255.0 for im in as_uint8]
    a = initialize_points(cameras[:3], as_uint8, num_threads=1, min_points=10)
    b = initialize_points(cameras[:3], as_float, num_threads=1, min_points=10)
    assert a.method == b.method == "sfm" and a.n_points >= 10
    np.testing.assert_array_equal(a.points, b.points)
    assert np.abs(a.colors.astype(int) - b.colors.astype(int)).max() <= 1


def test_no_warning_when_sfm_succeeds(scene, caplog: pytest.LogCaptureFixture) -> None:
    cameras, images, _ = scene
    with caplog.at_level(logging.WARNING, logger="radiant.sfm"):
        r = initialize_points(cameras[:3], images[:3], num_threads=2, min_points=10)
    assert r.method == "sfm"
    assert not [rec for rec in caplog.records if rec.levelno >= logging.WARNING]
