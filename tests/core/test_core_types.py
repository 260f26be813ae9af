"""Camera, Scene, ground frame and GaussianModel set algebra."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from radiant.data import Camera, Scene, estimate_up, ground_basis, to_ground
from radiant.gaussians import GaussianModel


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    f = target - center
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])  # rows: camera x (right), y (down), z (forward) in world
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ center
    return V


def make_camera(name: str, center) -> Camera:
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    return Camera(name, K, look_at(np.asarray(center, float), np.zeros(3), up=(0, 1, 0)), 64, 48)


def test_camera_center_and_scaling():
    cam = make_camera("a.png", [1.0, 2.0, 10.0])
    np.testing.assert_allclose(cam.center, [1, 2, 10], atol=1e-12)
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (32, 24)
    np.testing.assert_allclose(half.K[0], cam.K[0] / 2)
    np.testing.assert_allclose(half.viewmat, cam.viewmat)


def test_camera_in_view_is_in_front_and_inside_the_image() -> None:
    cam = make_camera("a.png", [0.0, 0.0, 10.0])  # looking at the origin down -z
    pts = np.array([[0.0, 0.0, 0.0],  # on its axis, 10 in front
                    [0.0, 0.0, 20.0],  # behind it
                    [50.0, 0.0, 0.0],  # in front, far outside the image
                    [3.2, 0.0, 0.0]])  # at the image's border (u = 32 + 100 * 3.2 / 10 = 64)
    seen, z = cam.in_view(pts)
    assert seen.tolist() == [True, False, False, True]
    np.testing.assert_allclose(z[[0, 1]], [10.0, -10.0])


@pytest.mark.parametrize("bad", ["nan", "size", "rot"])
def test_camera_rejects_bad_input(bad):
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    V = np.eye(4)
    w = 64
    if bad == "nan":
        V[0, 3] = np.nan
    elif bad == "size":
        w = 0
    else:
        V[:3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="cam"):
        Camera("cam", K, V, w, 48)


def test_ground_basis_z_up_is_xy_and_orthonormal():
    np.testing.assert_allclose(ground_basis(np.array([0, 0, 1.0])), [[1, 0, 0], [0, 1, 0]], atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        u = rng.normal(size=3)
        B = ground_basis(u)
        np.testing.assert_allclose(B @ B.T, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(B @ (u / np.linalg.norm(u)), 0, atol=1e-12)
    pts = rng.normal(size=(10, 3))
    np.testing.assert_allclose(to_ground(pts, np.array([0, 0, 2.0])), pts[:, :2])


def test_estimate_up_of_tilted_survey_plane():
    rng = np.random.default_rng(1)
    n = np.array([0.2, -0.1, 1.0])
    n /= np.linalg.norm(n)
    B = ground_basis(n)
    centers = rng.uniform(-10, 10, size=(50, 2)) @ B + 30 * n
    np.testing.assert_allclose(estimate_up(centers), n, atol=1e-9)


def test_scene_split_and_errors(tmp_path):
    cams = [make_camera(f"{i:03d}.png", [i, 0.0, 10.0]) for i in range(10)]
    from radiant.data import default_test_names

    scene = Scene(tmp_path, cams, tmp_path, test_names=default_test_names([c.name for c in cams]))
    assert [c.name for c in scene.test_cameras] == ["000.png", "008.png"]
    assert len(scene.train_cameras) == 8
    np.testing.assert_allclose(scene.ground_xy()[:, 0], np.arange(10), atol=1e-9)
    with pytest.raises(ValueError, match="no image named"):
        scene.camera("nope.png")
    with pytest.raises(ValueError, match="no cameras"):
        Scene(tmp_path, [], tmp_path)
    with pytest.raises(ValueError, match="duplicate"):
        Scene(tmp_path, [cams[0], cams[0]], tmp_path)


def random_model(n: int, degree: int = 3, seed: int = 0) -> GaussianModel:
    g = np.random.default_rng(seed)
    return GaussianModel.from_points(g.uniform(-1, 1, (n, 3)), g.integers(0, 256, (n, 3)).astype(np.uint8), degree)


def test_from_points_knn_scales_and_colors():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]], float)
    cols = np.array([[255, 0, 0]] * 5, np.uint8)
    m = GaussianModel.from_points(pts, cols, sh_degree=1)
    assert m.shN.shape == (5, 3, 3)
    # point 0: its three nearest neighbours are all at distance 1
    assert torch.allclose(m.activated_scales()[0], torch.ones(3))
    rgb = m.sh0[:, 0] * 0.28209479177387814 + 0.5
    assert torch.allclose(rgb[0], torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)
    assert torch.allclose(m.activated_opacities(), torch.full((5,), 0.1))


def test_concatenate_select_crop_nbytes():
    a, b = random_model(30, 3, 0), random_model(20, 1, 1)
    c = GaussianModel.concatenate([a, b])
    assert len(c) == 50 and c.sh_degree == 3
    assert torch.equal(c.means[:30], a.means) and torch.equal(c.shN[30:, 3:], torch.zeros(20, 12, 3))
    assert c.nbytes() == 50 * (3 + 3 + 4 + 1 + 3 + 45) * 4
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    inside = c.crop_to_polygon(square, np.array([0, 0, 1.0]))
    xy = c.means[:, :2]
    expect = ((xy >= 0) & (xy <= 1)).all(1)
    assert len(inside) == int(expect.sum())
    assert torch.equal(inside.means, c.means[expect])
    with pytest.raises(ValueError, match="cannot concatenate an empty list"):
        GaussianModel.concatenate([])
