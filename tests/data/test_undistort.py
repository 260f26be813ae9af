"""Distorted COLMAP models load undistorted (pycolmap's undistorter), once, from a cache keyed by content.

The images are an analytic function of the normalised pinhole coordinates (x, y) = K⁻¹·pixel, so
the pinhole reference of any camera is known exactly: a distorted image samples it at the
undistorted coordinates of each distorted pixel; the loaded copy, with its own pinhole K', must
show at pixel q what the reference shows at K'⁻¹·q.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from data_scenes import look_at
from PIL import Image

from radiant.data import ImageLoader, SceneError, load_scene
from radiant.data.undistort import distorted_cameras, read_camera_models

W, H = 160, 120
FX, FY, CX, CY = 130.0, 128.0, 80.5, 59.5
MODELS = {  # model -> (parameters, k1 k2 p1 p2 k3 k4 k5 k6 of the same distortion)
    "SIMPLE_RADIAL": ([FX, CX, CY, -0.12], (-0.12, 0, 0, 0, 0, 0, 0, 0)),
    "RADIAL": ([FX, CX, CY, -0.12, 0.03], (-0.12, 0.03, 0, 0, 0, 0, 0, 0)),
    "OPENCV": ([FX, FY, CX, CY, -0.12, 0.03, 0.002, -0.001], (-0.12, 0.03, 0.002, -0.001, 0, 0, 0, 0)),
    "FULL_OPENCV": ([FX, FY, CX, CY, -0.12, 0.03, 0.002, -0.001, 0.001, 0.01, 0.0, 0.0],
                    (-0.12, 0.03, 0.002, -0.001, 0.001, 0.01, 0.0, 0.0)),
}


def pattern(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:  # [..., 3] in [0, 1]
    """The scene every camera sees, as a smooth function of its normalised coordinates."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(3):
        a, b, c, d, ph = rng.uniform(3, 9), rng.uniform(-9, 9), rng.uniform(4, 12), rng.uniform(-6, 6), rng.uniform(0, 6)
        out.append(0.5 + 0.25 * np.sin(a * x + b * y + ph) + 0.2 * np.cos(c * y - d * x))
    return np.clip(np.stack(out, axis=-1), 0, 1)


def distort(x: np.ndarray, y: np.ndarray, k: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's FULL_OPENCV distortion of normalised coordinates (the other models are special cases)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort(xd: np.ndarray, yd: np.ndarray, k: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    x, y = xd.copy(), yd.copy()
    for _ in range(100):  # fixed point: x = x_d - (distort(x) - x)
        dx, dy = distort(x, y, k)
        x, y = x - (dx - xd), y - (dy - yd)
    return x, y


def focal_y(model: str) -> float:
    return FY if model.endswith("OPENCV") else FX


def pixel_grid(w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)


def write_distorted_scene(root: Path, model: str, *, n: int = 3, binary: bool = False) -> list[np.ndarray]:
    """A COLMAP scene of ``n`` cameras of ``model``; returns their viewmats."""
    params, k = MODELS[model]
    (root / "images").mkdir(parents=True)
    u, v = pixel_grid(W, H)
    x, y = undistort((u - CX) / FX, (v - CY) / focal_y(model), k)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=W, height=H, params=params, camera_id=1))
    viewmats = []
    for i in range(n):
        name = f"img_{i}.png"
        Image.fromarray(np.round(pattern(x, y, i) * 255).astype(np.uint8)).save(root / "images" / name)
        V = look_at(np.array([3.0 * i, 0.0, 10.0]), np.array([3.0 * i + 1.0, 2.0, 0.0]))
        viewmats.append(V)
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i + 1),
                                         pycolmap.Rigid3d(V[:3, :4]))
    for p in np.random.default_rng(0).uniform(-5, 5, (20, 3)):
        rec.add_point3D(p, pycolmap.Track(), np.array([10, 200, 30], np.uint8))
    (root / "sparse/0").mkdir(parents=True)
    (rec.write_binary if binary else rec.write_text)(str(root / "sparse/0"))
    return viewmats


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(-10 * np.log10(np.mean((a - b) ** 2)))


@pytest.mark.parametrize("model", list(MODELS))
def test_distorted_model_loads_undistorted_like_the_pinhole_reference(
    model: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = tmp_path / "scene"
    viewmats = write_distorted_scene(root, model)
    assert set(distorted_cameras(root / "sparse/0").values()) == {model}
    cache = tmp_path / "cache"
    with caplog.at_level(logging.WARNING, logger="radiant.data.undistort"):
        scene = load_scene(root, cache_dir=cache)
    assert any("undistorted to PINHOLE once" in r.getMessage() and model in r.getMessage() for r in caplog.records)
    assert scene.image_dir.is_relative_to(cache / "undistorted") and scene.root == root
    assert scene.points.shape == (20, 3) and (scene.point_colors == [10, 200, 30]).all()
    loader = ImageLoader(scene)
    for i, cam in enumerate(scene.cameras):
        np.testing.assert_allclose(cam.viewmat, viewmats[i], atol=1e-9)  # poses unchanged
        assert cam.K[0, 1] == 0 and abs(cam.width - W) < W * 0.2 and abs(cam.height - H) < H * 0.2
        u, v = pixel_grid(cam.width, cam.height)
        expected = pattern((u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], i)
        got = loader.load(cam.name)
        inner = (slice(2, -2), slice(2, -2))  # the undistorter's border pixels interpolate from outside
        undistorted = psnr(got[inner], expected[inner])
        # the distorted original read as if it were a pinhole image is far off: the check has teeth
        raw = np.asarray(Image.open(root / "images" / cam.name), np.float64) / 255
        ur, vr = pixel_grid(W, H)
        as_pinhole = psnr(raw, pattern((ur - CX) / FX, (vr - CY) / focal_y(model), i))
        assert undistorted > 50.0 and as_pinhole < undistorted - 15.0, (model, undistorted, as_pinhole)  # 57 vs 30-33


def test_the_copy_is_made_once_and_remade_when_the_scene_changes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = tmp_path / "scene"
    write_distorted_scene(root, "OPENCV", binary=True)
    assert read_camera_models(root / "sparse/0")[1] == ("OPENCV", MODELS["OPENCV"][0])
    cache = tmp_path / "cache"
    first = load_scene(root, cache_dir=cache)
    copies = sorted(p.name for p in (cache / "undistorted").iterdir() if not p.name.startswith("."))
    assert len(copies) == 1 and copies[0].startswith("scene-")
    stamp = (first.image_dir / "img_0.png").stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="radiant.data.undistort"):
        again = load_scene(root, cache_dir=cache)
    assert again.image_dir == first.image_dir and (again.image_dir / "img_0.png").stat().st_mtime_ns == stamp
    assert any("using the undistorted copy cached" in r.getMessage() for r in caplog.records)
    assert [c.K.tolist() for c in again.cameras] == [c.K.tolist() for c in first.cameras]

    image = root / "images" / "img_1.png"  # a changed image is a different scene
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(image)
    os.utime(image, ns=(stamp + 10**9, stamp + 10**9))
    changed = load_scene(root, cache_dir=cache)
    assert changed.image_dir != first.image_dir
    assert ImageLoader(changed).load("img_1.png").max() < 0.01
    assert len([p for p in (cache / "undistorted").iterdir() if not p.name.startswith(".")]) == 2


def test_a_distorted_scene_with_a_missing_image_names_it_and_caches_nothing(tmp_path: Path) -> None:
    root = tmp_path / "scene"
    write_distorted_scene(root, "SIMPLE_RADIAL")
    (root / "images" / "img_2.png").unlink()
    cache = tmp_path / "cache"
    with pytest.raises(SceneError, match=r"images: 1 image file\(s\) missing: \['img_2.png'\]"):
        load_scene(root, cache_dir=cache)
    assert not (cache / "undistorted").exists() or not [
        p for p in (cache / "undistorted").iterdir() if not p.name.endswith(".lock")]


def test_default_cache_is_radiant_cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "scene"
    write_distorted_scene(root, "RADIAL", n=2)
    monkeypatch.setenv("RADIANT_CACHE_DIR", str(tmp_path / "env-cache"))
    scene = load_scene(root)
    assert scene.image_dir.is_relative_to(tmp_path / "env-cache" / "undistorted")
