"""Device SfM at the resolution SfM needs, not at the training downscale.

The measured case this is built from: 8 views of the test plane at 320×240, trained at downscale 4
(80×60). SfM on the 80×60 images verifies no pair and falls back to frustum samples; on the
320×240 originals it verifies 28 pairs and triangulates ~900 points on the plane.
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from sfm_scenes import plane_scene

from radiant.data import Camera
from radiant.runtime.messages import DeviceTask
from radiant.runtime.roles import Device, DeviceConfig
from radiant.sfm import DEFAULT_MAX_IMAGE_SIZE, InitResult, SfMOptions, initialize_points, sfm_downscale


def camera(w: int, h: int) -> Camera:
    return Camera("a.png", np.array([[w, 0.0, w / 2], [0.0, w, h / 2], [0, 0, 1]]), np.eye(4), w, h)


def test_sfm_downscale_brings_the_long_side_to_the_limit_and_never_upscales() -> None:
    assert DEFAULT_MAX_IMAGE_SIZE == SfMOptions().max_image_size == 1600
    from radiant.cli.train import SFM_MAX_SIZE  # written out there: the command's help imports no pycolmap

    assert SFM_MAX_SIZE == DEFAULT_MAX_IMAGE_SIZE
    assert sfm_downscale([camera(4000, 3000)]) == pytest.approx(2.5)
    assert sfm_downscale([camera(3000, 4000), camera(1000, 800)], 1000) == pytest.approx(4.0)
    assert sfm_downscale([camera(320, 240)]) == 1.0
    assert sfm_downscale([]) == 1.0
    with pytest.raises(ValueError, match="positive"):
        sfm_downscale([camera(320, 240)], 0)


@pytest.fixture(scope="module")
def plane_views(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Camera], object]:
    root = tmp_path_factory.mktemp("plane320")
    cameras, images, _ = plane_scene(8, 320, 240)
    for cam, img in zip(cameras, images, strict=True):
        Image.fromarray(np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)).save(root / cam.name)
    return cameras, root


def run_device(cameras: list[Camera], root: object, sfm: dict) -> tuple[object, list[InitResult], list]:
    """The device's result, what its initializer returned and the image sizes it was given."""
    from radiant.train import TrainConfig

    results: list[InitResult] = []
    sizes: list = []

    def recording_initializer(cams: list[Camera], ims: list[np.ndarray], **kw: object) -> InitResult:
        sizes.append([(c.width, c.height) for c in cams])
        results.append(initialize_points(cams, ims, **kw))
        return results[-1]

    cfg = DeviceConfig("d0", "e0", root, TrainConfig(iters=5, num_threads=2, backend="torch"),  # type: ignore[arg-type]
                       downscale=4.0, sfm={"num_threads": 2, "matcher": "exhaustive", "matching": "colmap", **sfm})
    result = Device(cfg, initializer=recording_initializer).run(DeviceTask("d0", "e0", tuple(cameras)))
    return result, results, sizes


def test_a_device_finds_points_at_full_resolution_where_its_training_size_finds_none(plane_views) -> None:
    cameras, root = plane_views
    # SfM held to the training size (80 px long side = downscale 4): nothing verifies, fallback
    small, _, sizes = run_device(cameras, root, {"max_image_size": 80})
    assert sizes == [[(80, 60)] * 8]
    assert small.init_method == "fallback"
    assert small.n_verified_pairs == 0
    assert small.sfm_long_side == 80
    # the default: SfM on the 320×240 originals, training still at 80×60
    full, inits, sizes = run_device(cameras, root, {})
    assert sizes == [[(320, 240)] * 8]
    assert full.init_method == "sfm"
    assert full.sfm_long_side == 320
    assert full.n_verified_pairs >= 20
    assert full.n_points >= 300
    assert all((c.width, c.height) == (80, 60) for c in full.cameras)
    assert len(full.model) > 0
    # in world coordinates: the plane is z = 0, the cameras 5 units above it
    assert float(np.median(np.abs(inits[0].points[:, 2]))) < 0.05


def test_init_cameras_and_images_go_together_and_match_the_training_views(plane_views) -> None:
    from radiant.train import TrainConfig, train_from_images

    cameras, _ = plane_views
    small = [c.scaled(0.25) for c in cameras]
    small_images = [np.zeros((c.height, c.width, 3), np.float32) for c in small]
    full_images = [np.zeros((c.height, c.width, 3), np.float32) for c in cameras]
    with pytest.raises(ValueError, match="give both or neither"):
        train_from_images(small, small_images, TrainConfig(iters=1), init_cameras=cameras)
    with pytest.raises(ValueError, match="same order"):
        train_from_images(small, small_images, TrainConfig(iters=1), init_cameras=cameras[::-1],
                          init_images=full_images)
    with pytest.raises(ValueError, match="7 images"):
        train_from_images(small, small_images, TrainConfig(iters=1), init_cameras=cameras,
                          init_images=full_images[:7])
