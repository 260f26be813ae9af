"""ImageLoader: downscaled cameras and pixels, colour modes, memory LRU and disk caches."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from data_scenes import H, W, aerial_cameras, write_colmap_scene
from PIL import Image

from radiant.data import ImageLoader, SceneError, load_scene


@pytest.fixture()
def scene_dir(tmp_path: Path) -> Path:
    return write_colmap_scene(tmp_path / "scene", aerial_cameras(4))


def test_full_size_pixels(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    loader = ImageLoader(scene)
    name = scene.names[1]
    img = loader.load(name)
    want = np.asarray(Image.open(scene_dir / "images" / name), dtype=np.float32) / 255.0
    assert img.dtype == np.float32 and img.shape == (H, W, 3)
    np.testing.assert_array_equal(img, want)
    assert loader.camera(name) is scene.camera(name)  # no downscale: the scene's own camera
    assert loader.path(name) == scene_dir / "images" / name


def test_downscale_is_box_filter_with_matching_camera(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    loader = ImageLoader(scene, downscale=2)
    name = scene.names[0]
    img = loader.load(name)
    assert img.shape == (H // 2, W // 2, 3)
    full = np.asarray(Image.open(scene_dir / "images" / name), dtype=np.float64)
    block_mean = full.reshape(H // 2, 2, W // 2, 2, 3).mean(axis=(1, 3)) / 255.0
    np.testing.assert_allclose(img, block_mean, atol=0.5 / 255 + 1e-6)  # 8-bit rounding of the mean only
    cam, full_cam = loader.camera(name), scene.camera(name)
    assert (cam.width, cam.height) == (W // 2, H // 2)
    np.testing.assert_allclose(cam.K[:2], full_cam.K[:2] / 2)
    np.testing.assert_array_equal(cam.viewmat, full_cam.viewmat)
    # a world point projects to the same relative image position at both sizes
    p = np.array([1.0, -2.0, 0.5])
    x_full = full_cam.K @ (full_cam.R @ p + full_cam.t)
    x_half = cam.K @ (cam.R @ p + cam.t)
    np.testing.assert_allclose(x_half[:2] / x_half[2], x_full[:2] / x_full[2] / 2)


def test_non_integer_downscale(scene_dir: Path) -> None:
    loader = ImageLoader(load_scene(scene_dir), downscale=3.0)
    name = loader.names[0]
    cam = loader.camera(name)
    assert loader.load(name).shape == (cam.height, cam.width, 3) == (round(H / 3), round(W / 3), 3)
    with pytest.raises(ValueError, match="downscale"):
        ImageLoader(load_scene(scene_dir), downscale=0.5)


def test_rgba_composited_on_background_and_grey_replicated(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    a, b = scene.names[0], scene.names[1]
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., :3] = (200, 100, 50)
    rgba[: H // 2, :, 3] = 255  # top half opaque, bottom half transparent
    rgba[H // 2 :, : W // 2, 3] = 0
    rgba[H // 2 :, W // 2 :, 3] = 128
    Image.fromarray(rgba, "RGBA").save(scene_dir / "images" / a)
    grey = np.arange(H * W, dtype=np.uint8).reshape(H, W)
    Image.fromarray(grey, "L").save(scene_dir / "images" / b)
    scene.background = (1.0, 0.0, 0.5)
    loader = ImageLoader(scene)
    img = loader.load(a)
    np.testing.assert_allclose(img[0, 0], np.array([200, 100, 50]) / 255, atol=1e-7)
    np.testing.assert_allclose(img[-1, 0], [1.0, 0.0, 0.5], atol=1 / 255)
    mix = (np.array([200, 100, 50]) / 255) * (128 / 255) + np.array([1.0, 0.0, 0.5]) * (1 - 128 / 255)
    np.testing.assert_allclose(img[-1, -1], mix, atol=0.5 / 255 + 1e-6)
    g = loader.load(b)
    np.testing.assert_array_equal(g[..., 0], grey / np.float32(255))
    np.testing.assert_array_equal(g[..., 0], g[..., 2])


def test_memory_cache_is_bounded_lru(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    a, b, c = scene.names[:3]
    loader = ImageLoader(scene, memory_cache_bytes=2 * H * W * 3)  # room for two images
    first = loader.load(a)
    first[:] = 0  # callers get their own copy: the cache is not corrupted
    assert loader.decodes == 1
    np.testing.assert_array_equal(loader.load(a), np.asarray(Image.open(loader.path(a)), np.float32) / 255)
    assert loader.decodes == 1
    loader.load(b)
    loader.load(a)  # a is now the most recently used
    loader.load(c)  # evicts b
    assert loader.decodes == 3
    loader.load(a)
    assert loader.decodes == 3
    loader.load(b)
    assert loader.decodes == 4
    off = ImageLoader(scene, memory_cache_bytes=0)
    off.load(a)
    off.load(a)
    assert off.decodes == 2


def test_disk_cache(scene_dir: Path, tmp_path: Path) -> None:
    scene = load_scene(scene_dir)
    cache = tmp_path / "cache"
    first = ImageLoader(scene, downscale=2, cache_dir=cache)
    imgs = {n: first.load(n) for n in scene.names}
    assert first.decodes == len(scene.names)
    files = sorted(os.listdir(cache))
    assert len(files) == len(scene.names) and all(f.endswith(".npy") and not f.startswith(".") for f in files)
    second = ImageLoader(scene, downscale=2, cache_dir=cache)
    for n in scene.names:
        np.testing.assert_array_equal(second.load(n), imgs[n])
    assert second.decodes == 0
    # a different size is a different cache entry
    full = ImageLoader(scene, downscale=1, cache_dir=cache)
    full.load(scene.names[0])
    assert full.decodes == 1
    # a changed source image is decoded again, not served stale
    name = scene.names[0]
    new = np.full((H, W, 3), 7, np.uint8)
    Image.fromarray(new).save(scene_dir / "images" / name)
    os.utime(scene_dir / "images" / name, ns=(1, 1))
    third = ImageLoader(scene, downscale=2, cache_dir=cache)
    np.testing.assert_allclose(third.load(name), 7 / 255, atol=1e-7)
    assert third.decodes == 1
    # a corrupt cache file is rebuilt
    for f in cache.iterdir():
        f.write_bytes(b"junk")
    fourth = ImageLoader(scene, downscale=2, cache_dir=cache)
    np.testing.assert_array_equal(fourth.load(scene.names[1]), imgs[scene.names[1]])
    assert fourth.decodes == 1
    fifth = ImageLoader(scene, downscale=2, cache_dir=cache)  # the rebuilt file is read, not decoded again
    np.testing.assert_array_equal(fifth.load(scene.names[1]), imgs[scene.names[1]])
    assert fifth.decodes == 0


def test_only_scene_images_can_be_loaded(scene_dir: Path) -> None:
    loader = ImageLoader(load_scene(scene_dir))
    (scene_dir / "secret.png").write_bytes(b"x")
    for bad in ("../secret.png", "missing.png", str(scene_dir / "secret.png")):
        with pytest.raises(ValueError, match="no image named"):
            loader.load(bad)


def test_image_changed_after_loading_scene(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    name = scene.names[2]
    Image.fromarray(np.zeros((H, W + 2, 3), np.uint8)).save(scene_dir / "images" / name)
    with pytest.raises(SceneError, match=rf"{name}: image is {W + 2}x{H} but its camera says {W}x{H}"):
        ImageLoader(scene).load(name)
    (scene_dir / "images" / name).unlink()
    with pytest.raises(SceneError, match=rf"{name}: image file is missing"):
        ImageLoader(scene).load(name)
    with pytest.raises(SceneError, match=rf"{name}: image file is missing"):
        ImageLoader(scene, cache_dir=scene_dir / "cache").load(name)


def test_loader_cameras_follow_the_scene(scene_dir: Path) -> None:
    scene = load_scene(scene_dir)
    loader = ImageLoader(scene, downscale=4)
    cams = loader.cameras()
    assert [c.name for c in cams] == scene.names
    assert all((c.width, c.height) == (round(W / 4), round(H / 4)) for c in cams)
