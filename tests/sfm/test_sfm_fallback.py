"""The fallback initialisation (points in the frusta) and the input checks of initialize_points."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from sfm_scenes import look_at, plane_scene, project

from radiant.data import Camera
from radiant.sfm import SfMInputError, estimate_depth_range, initialize_points, sample_frusta


@pytest.fixture(scope="module")
def scene() -> tuple[list[Camera], list[np.ndarray], np.ndarray]:
    return plane_scene(n_views=6, width=128, height=96, seed=1)


def _inside_frustum(cam: Camera, points: np.ndarray, near: float, far: float, tol: float = 1e-4) -> np.ndarray:
    uv, z = project(cam, points)
    return (
        (z >= near * (1 - tol))
        & (z <= far * (1 + tol))
        & (uv[:, 0] >= -tol)
        & (uv[:, 0] <= cam.width + tol)
        & (uv[:, 1] >= -tol)
        & (uv[:, 1] <= cam.height + tol)
    )


def test_textureless_views_fall_back_inside_the_frusta(scene, caplog: pytest.LogCaptureFixture) -> None:
    cameras, images, _ = scene
    grey = [np.full_like(im, 0.25) for im in images]
    with caplog.at_level(logging.WARNING, logger="radiant.sfm"):
        r = initialize_points(cameras, grey, num_threads=2, fallback_points=3000)
    assert r.method == "fallback"
    assert "fallback" in r.message and "no image pair has verified matches" in r.message
    assert any("fell back" in rec.getMessage() for rec in caplog.records if rec.levelno == logging.WARNING)
    assert r.n_points == r.n_fallback_points == 3000 and r.n_sfm_points == 0
    assert r.points.dtype == np.float32 and r.colors.dtype == np.uint8
    assert r.depth_range is not None
    near, far = r.depth_range
    # Cameras 5 units above the plane, axes converging just below it: the range brackets the plane.
    assert 0 < near < 5.0 < far
    inside_any = np.zeros(r.n_points, dtype=bool)
    for cam in cameras:
        inside_any |= _inside_frustum(cam, r.points, near, far)
    assert inside_any.all()
    # Every camera got its share.
    per_camera = [int(_inside_frustum(cam, r.points, near, far).sum()) for cam in cameras]
    assert min(per_camera) >= 3000 // len(cameras)
    np.testing.assert_array_equal(r.colors, np.full((r.n_points, 3), 64, np.uint8))  # 0.25 * 255 rounded


def test_single_image_falls_back_with_pixel_colours(scene) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras[:1], images[:1], fallback_points=2000, fallback_depth=(2.0, 6.0))
    assert r.method == "fallback" and "single image" in r.message
    assert r.matcher == "none" and r.depth_range == (2.0, 6.0)
    cam, image = cameras[0], images[0]
    assert _inside_frustum(cam, r.points, 2.0, 6.0).all()
    uv, _ = project(cam, r.points)
    col = np.clip(np.floor(uv[:, 0]).astype(int), 0, cam.width - 1)
    row = np.clip(np.floor(uv[:, 1]).astype(int), 0, cam.height - 1)
    expected = np.clip(np.rint(image[row, col] * 255), 0, 255).astype(np.uint8)
    # Points sit exactly on pixel rays, so re-projection lands in the same pixel (bar float32 rounding at edges).
    assert np.mean(np.all(r.colors == expected, axis=1)) > 0.98


def test_the_fallback_count_per_image_caps_small_sets(scene) -> None:
    """A device with one image samples per-image density, not a whole set's count (issue 12: a
    one-image device's 10,000 random points trained 3.5-6x its predicted time)."""
    cameras, images, _ = scene
    one = initialize_points(cameras[:1], images[:1], fallback_points=2000, fallback_points_per_image=300,
                            fallback_depth=(2.0, 6.0))
    assert one.method == "fallback" and one.n_points == one.n_fallback_points == 300
    few = initialize_points(cameras[:1], images[:1], fallback_points=2000, fallback_points_per_image=5000,
                            fallback_depth=(2.0, 6.0))
    assert few.n_points == 2000  # fallback_points stays the cap
    floor = initialize_points(cameras[:1], images[:1], fallback_points=2000, fallback_points_per_image=10,
                              min_points=150, fallback_depth=(2.0, 6.0))
    assert floor.n_points == 150  # and min_points the floor
    with pytest.raises(SfMInputError, match="fallback_points_per_image"):
        initialize_points(cameras[:1], images[:1], fallback_points_per_image=0)


def test_too_few_points_keeps_them_and_takes_depths_from_them(scene) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras, images, num_threads=2, min_points=5000, fallback_points=1000)
    assert r.method == "fallback" and "min_points=5000" in r.message
    # matching="auto" retried with pose-guided matching before falling back.
    assert "tried colmap matching" in r.message and "then guided matching" in r.message
    assert r.n_sfm_points > 0 and r.n_points == 5000 == r.n_sfm_points + r.n_fallback_points
    # The triangulated points come first and still lie on the plane.
    assert np.median(np.abs(r.points[: r.n_sfm_points, 2])) < 0.05
    assert r.depth_range is not None
    near, far = r.depth_range
    assert 4.0 < near < far < 8.0  # depths of plane points seen from 5 units above, tilted
    assert "triangulated points" in r.message


def test_depth_range_sources() -> None:
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    # Parallel nadir cameras: no convergence point, no points -> camera spread.
    nadir = [Camera(f"n{i}", K, look_at(np.array([i * 2.0, 0, 10]), np.array([i * 2.0, 0.001, 0])), 64, 48) for i in range(3)]
    (near, far), source = estimate_depth_range(nadir)
    assert "spread" in source and (near, far) == pytest.approx((2.0, 8.0))
    # With points below them, their depths win.
    points = np.stack([np.linspace(0, 4, 50), np.zeros(50), np.zeros(50)], axis=1)
    (near, far), source = estimate_depth_range(nadir, points)
    assert "triangulated" in source and near == pytest.approx(10.0, rel=1e-3) and far >= near * 1.5
    # Converging cameras: around the meeting point.
    ring = [Camera(f"r{i}", K, look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 3]), np.zeros(3)), 64, 48)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 5, endpoint=False))]
    (near, far), source = estimate_depth_range(ring)
    assert "converge" in source and (near, far) == pytest.approx((2.5, 7.5))
    with pytest.raises(ValueError, match="near < far"):
        estimate_depth_range(ring, depth_range=(5.0, 1.0))
    # Oblique cameras of two serpentine lines, 40 above the ground and heading apart: their axes pass
    # each other 10 apart, 2.8 in front of either, where neither looks (it gave 1.4 to 4.2 before)
    east = Camera("e", K, look_at(np.array([0.0, 0, 40]), np.array([40.0, 0, 0])), 64, 48)
    west = Camera("w", K, look_at(np.array([4.0, 10, 40]), np.array([-36.0, 10, 0])), 64, 48)
    (near, far), source = estimate_depth_range([east, west])
    assert "no depth cue" in source and near > 5.0


def test_sample_frusta_shares_and_bounds(scene) -> None:
    cameras, images, _ = scene
    pts, cols = sample_frusta(cameras[:3], images[:3], 10, (1.0, 2.0), np.random.default_rng(0))
    assert pts.shape == (10, 3) and cols.shape == (10, 3)
    assert _inside_frustum(cameras[0], pts[:4], 1.0, 2.0).all()  # 10 = 4 + 3 + 3
    assert _inside_frustum(cameras[1], pts[4:7], 1.0, 2.0).all()
    assert _inside_frustum(cameras[2], pts[7:], 1.0, 2.0).all()


def test_max_points_caps_the_fallback(scene) -> None:
    cameras, images, _ = scene
    r = initialize_points(cameras[:1], images[:1], max_points=77, fallback_depth=(1.0, 3.0))
    assert r.method == "fallback" and r.n_points == 77


def _bad_viewmat_camera(cam: Camera) -> Camera:
    bad = Camera(cam.name, cam.K, cam.viewmat.copy(), cam.width, cam.height)
    bad.viewmat[0, 3] = np.nan  # arrays stay writable after construction
    return bad


@pytest.mark.parametrize(
    ("case", "pattern"),
    [
        ("empty", "no cameras given"),
        ("count", "2 cameras but 1 images"),
        ("size", r"image is 64x96 but the camera is 128x96"),
        ("gray", r"expected an \[H, W, 3\] array"),
        ("nan_pose", "non-finite intrinsics or pose"),
        ("nan_image", "non-finite values"),
        ("range", r"must lie in \[0, 1\]"),
        ("dtype", "neither uint8 nor float"),
        ("matcher", "matcher must be one of"),
        ("min_points", "min_points must be >= 0"),
        ("threads", "num_threads must be positive"),
        ("track", "min_track_length must be >= 2"),
        ("not_camera", "not a radiant.data.Camera"),
    ],
)
def test_bad_inputs_are_clear_errors(scene, case: str, pattern: str) -> None:
    cameras, images, _ = scene
    cams, ims = list(cameras[:2]), list(images[:2])
    kwargs: dict = {}
    if case == "empty":
        cams, ims = [], []
    elif case == "count":
        ims = ims[:1]
    elif case == "size":
        ims[1] = ims[1][:, :64]
    elif case == "gray":
        ims[0] = ims[0][..., 0]
    elif case == "nan_pose":
        cams[1] = _bad_viewmat_camera(cams[1])
    elif case == "nan_image":
        ims[0] = ims[0].copy()
        ims[0][3, 3, 1] = np.nan
    elif case == "range":
        ims[0] = ims[0] * 255.0
    elif case == "dtype":
        ims[0] = (ims[0] * 100).astype(np.int32)
    elif case == "matcher":
        kwargs["matcher"] = "vocabtree"
    elif case == "min_points":
        kwargs["min_points"] = -1
    elif case == "threads":
        kwargs["num_threads"] = 0
    elif case == "track":
        kwargs["min_track_length"] = 1
    elif case == "not_camera":
        cams[0] = "view00.png"  # type: ignore[call-overload]
    with pytest.raises(ValueError, match=pattern):
        initialize_points(cams, ims, **kwargs)


def test_pycolmap_failure_falls_back(scene, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    import pycolmap

    cameras, images, _ = scene

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("simulated triangulation failure")

    monkeypatch.setattr(pycolmap, "triangulate_points", broken)
    with caplog.at_level(logging.WARNING, logger="radiant.sfm"):
        r = initialize_points(cameras[:3], images[:3], num_threads=2, fallback_points=500)
    assert r.method == "fallback" and "pycolmap failed: simulated triangulation failure" in r.message
    assert r.n_points == 500 and r.n_features > 0
    assert any(rec.levelno == logging.WARNING for rec in caplog.records)
