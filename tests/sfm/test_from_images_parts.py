"""The parts of ``from-images`` that need no SfM: the similarity, levelling, matcher choice, options."""

from __future__ import annotations

import numpy as np
import pytest

from radiant.sfm.from_images import FromImagesOptions, choose_matcher
from radiant.sfm.from_images.align import is_collinear, level_by_estimated_up, rotation_to_z, umeyama
from radiant.sfm.from_images.folder import video_like


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def test_umeyama_recovers_a_similarity() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(12, 3))
    R, s, t = random_rotation(rng), 3.7, np.array([10.0, -4.0, 2.5])
    T = umeyama(src, s * src @ R.T + t)
    np.testing.assert_allclose(T.R, R, atol=1e-10)
    assert T.scale == pytest.approx(s) and np.allclose(T.t, t)
    np.testing.assert_allclose(T.apply(src), s * src @ R.T + t, atol=1e-9)
    assert np.allclose(T.matrix()[:, :3], s * R)


def test_rotation_to_z_and_levelling() -> None:
    rng = np.random.default_rng(1)
    for up in [*rng.normal(size=(5, 3)), [0, 0, 1.0], [0, 0, -1.0]]:
        u = np.asarray(up) / np.linalg.norm(up)
        R = rotation_to_z(u)
        assert np.allclose(R @ u, [0, 0, 1]) and np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) > 0
    tilt = random_rotation(rng)  # a survey at z = 10 looking down, seen in a rotated frame
    centers = np.column_stack([rng.uniform(-20, 20, 15), rng.uniform(-20, 20, 15), np.full(15, 10.0)]) @ tilt.T
    forwards = np.tile([0.1, 0.0, -1.0], (15, 1)) @ tilt.T
    T = level_by_estimated_up(centers, forwards)
    level = T.apply(centers)
    assert np.allclose(level.mean(0), 0, atol=1e-9) and np.ptp(level[:, 2]) < 1e-9
    assert ((forwards @ T.R.T)[:, 2] < 0).all()


def test_collinear_fixes_are_detected() -> None:
    line = np.outer(np.linspace(0, 100, 8), [1.0, 2.0, 0.1])
    assert is_collinear(line) and is_collinear(line[:2])
    assert not is_collinear(line + np.column_stack([np.zeros(8), np.tile([0, 20.0], 4), np.zeros(8)]))


def test_video_like_names() -> None:
    assert video_like([f"frame_{i:05d}.png" for i in range(1, 30)])
    assert video_like([f"{i:06d}.jpg" for i in range(0, 300, 5)])
    assert not video_like([f"frame_{i}.png" for i in (1, 2, 40, 41, 90, 300)])
    assert not video_like(["a.jpg", "b.jpg", "c.jpg"])
    assert not video_like(["IMG_0001.JPG", "DSC_0002.JPG", "IMG_0003.JPG"])


def test_matcher_choice() -> None:
    assert choose_matcher("auto", 166, True, True)[0] == "spatial"
    assert choose_matcher("auto", 40, False, True)[0] == "exhaustive"
    assert choose_matcher("auto", 400, False, True)[0] == "sequential"
    assert choose_matcher("auto", 400, False, False)[0] == "exhaustive"
    assert choose_matcher("sequential", 10, True, False) == ("sequential", "asked for")


def test_options_are_checked() -> None:
    for bad in ({"matcher": "vocab"}, {"camera_model": "OPENCV_FISHEYE"}, {"camera_mode": "folder"},
                {"min_registered": 1.5}, {"max_image_size": 0}, {"num_threads": 0}):
        with pytest.raises(ValueError, match="from-images"):
            FromImagesOptions(**bad)  # type: ignore[arg-type]
    assert FromImagesOptions(num_threads=2).sfm_options("spatial").threads == 2


def test_quiet_colmap_silences_its_error_lines_too(capfd: pytest.CaptureFixture[str]) -> None:
    """COLMAP's glog ERROR lines ("Failed to create any sparse model") name failures our callers
    report in their own words: silent unless verbose, the level restored afterwards."""
    import pycolmap

    from radiant.sfm.stages import quiet_colmap

    before = pycolmap.logging.minloglevel
    with quiet_colmap(verbose=False):
        pycolmap.logging.error("radiant-test: quiet")
    with quiet_colmap(verbose=True):
        pycolmap.logging.error("radiant-test: verbose")
    err = capfd.readouterr().err
    assert "radiant-test: quiet" not in err and "radiant-test: verbose" in err
    assert pycolmap.logging.minloglevel == before
