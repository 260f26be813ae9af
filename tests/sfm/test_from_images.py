"""``radiant scene from-images``: SfM on a folder of photos, aligned to their EXIF GPS.

The photos are nine synthetic town views (``photo_scenes``) with the true camera centres as GPS
fixes; one unrelated noise image rides along (it cannot register: a warning, listed in sfm.json).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from photo_scenes import REF, exif_bytes, gps_of, render_survey, write_photos
from PIL import Image

from radiant.cli import main
from radiant.data import SceneError, load_scene
from radiant.sfm.from_images import PHASES, FromImagesOptions, scene_from_images
from radiant.sfm.from_images.gps import GpsFix, mean_fix, read_gps, to_enu

FAST = {"num_threads": 2, "max_image_size": 640}


@pytest.fixture(scope="module")
def survey() -> tuple[list, list]:
    return render_survey()


def _noise(path: Path, seed: int = 0, gps: tuple[float, float, float] | None = None) -> None:
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)).save(path, format="JPEG",
                                                                               exif=exif_bytes(gps))


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def gps_run(survey: tuple[list, list], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, list[str], list]:
    cameras, images = survey
    root = tmp_path_factory.mktemp("gps")
    write_photos(root / "photos", cameras, images, gps=True)
    _noise(root / "photos" / "ZZZ_noise.JPG", gps=REF)  # every photo has GPS: spatial matching
    messages: list[str] = []
    summary = scene_from_images(root / "photos", root / "scene", FromImagesOptions(**FAST), progress=messages.append)
    return root, summary, messages, cameras


def test_gps_run_registers_the_photos_and_lands_on_the_true_centres_in_metres(
    gps_run: tuple[Path, dict, list[str], list],
) -> None:
    root, summary, messages, cameras = gps_run
    assert summary["images"] == 10 and summary["registered"] == 9 and summary["unregistered"] == ["ZZZ_noise.JPG"]
    assert summary["gps_aligned"] is True and summary["matcher"] == "spatial"
    assert summary["points"] > 200 and 0 < summary["reprojection_error"] < 1.5
    assert set(summary["seconds"]) == {*PHASES, "total"}
    for phase in PHASES:
        assert any(f" {phase}]" in m for m in messages), phase
    assert any("ZZZ_noise.JPG" in m and "not registered" in m for m in messages)
    on_disk = json.loads((root / "scene" / "sfm.json").read_text())
    assert {"images", "registered", "points", "reprojection_error", "seconds", "gps_aligned"} <= set(on_disk)

    scene = load_scene(root / "scene")
    assert len(scene.cameras) == 9 and all(c.K[0, 1] == 0 for c in scene.cameras)
    fixes = [GpsFix(*row) for row in gps_of(np.stack([c.center for c in cameras]))]
    origin = mean_fix([*fixes, GpsFix(*REF)])  # the mean of every photo's fix, the noise image's too
    assert summary["gps"]["origin"] == pytest.approx(
        {"latitude": origin.latitude, "longitude": origin.longitude, "altitude": origin.altitude}, abs=1e-9)
    truth = dict(zip([c.name for c in cameras], to_enu(fixes, origin), strict=True))
    got = {c.name: c.center for c in scene.cameras}
    errors = np.array([np.linalg.norm(got[n] - truth[n]) for n in truth])
    assert errors.max() < 0.3, errors  # metres, on a 18 m × 18 m grid flown at 40 m (measured 0.07-0.12 m)
    assert summary["gps"]["residual_rms_m"] < 0.3 and summary["gps"]["scale"] > 0
    true_forward = {c.name: c.forward for c in cameras}
    for cam in scene.cameras:  # east-north-up: orientations match the world's (x east, y north, z up)
        assert np.degrees(np.arccos(np.clip(cam.forward @ true_forward[cam.name], -1, 1))) < 1.0
    assert (root / "scene" / "colmap" / "database.db").is_file()
    assert (root / "scene" / "colmap" / "sparse" / "0" / "cameras.bin").is_file()
    assert _leftovers(root) == []


def test_without_gps_it_still_works_with_up_estimated(
    survey: tuple[list, list], tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    cameras, images = survey
    write_photos(tmp_path / "photos", cameras, images, gps=False)
    assert main(["scene", "from-images", "--images", str(tmp_path / "photos"), "--out", str(tmp_path / "scene"),
                 "--threads", "2", "--max-image-size", "640"]) == 0
    captured = capsys.readouterr()
    assert "from-images: [1/6 read] 9 photos" in captured.err and "0 with GPS" in captured.err
    assert "not GPS-aligned" in captured.out
    summary = json.loads((tmp_path / "scene" / "sfm.json").read_text())
    assert summary["registered"] == 9 and summary["gps_aligned"] is False and summary["matcher"] == "exhaustive"
    scene = load_scene(tmp_path / "scene")
    forwards = np.stack([c.forward for c in scene.cameras])
    assert forwards.mean(0)[2] < -0.95  # the cameras look down: +z is up
    assert np.abs(scene.centers().mean(0)).max() < 1e-6  # centred


def test_errors_name_the_folder_and_leave_nothing(tmp_path: Path) -> None:
    photos, out = tmp_path / "photos", tmp_path / "scene"
    with pytest.raises(SceneError, match="image folder does not exist"):
        scene_from_images(photos, out)
    photos.mkdir()
    (photos / "notes.txt").write_text("no photos here")
    with pytest.raises(SceneError, match=r"photos: no images found"):
        scene_from_images(photos, out)
    (tmp_path / "survey" / "images").mkdir(parents=True)
    _noise(tmp_path / "survey" / "images" / "a.jpg")  # a scene-like folder: the photos one level down
    with pytest.raises(SceneError, match=r"survey: no images found .*subfolder images/ holds photos: "
                                         r"pass --images .*survey/images"):
        scene_from_images(tmp_path / "survey", out)
    assert not out.exists()
    _noise(photos / "a.jpg")
    with pytest.raises(SceneError, match=r"only 1 image \(a.jpg\): a scene needs at least 3"):
        scene_from_images(photos, out)
    _noise(photos / "a2.jpg")  # two photos: a pair, which the mapper keeps no model of
    with pytest.raises(SceneError, match=r"only 2 images \(a.jpg, a2.jpg\): a scene needs at least 3"):
        scene_from_images(photos, out)
    (photos / "a2.jpg").unlink()
    (photos / "b.jpg").write_bytes(b"\xff\xd8 not really a JPEG")
    (photos / "c.png").write_bytes(b"")
    with pytest.raises(SceneError, match=r"2 unreadable image file\(s\): b.jpg \(.*\); c.png"):
        scene_from_images(photos, out)
    (photos / "b.jpg").unlink()
    (photos / "c.png").unlink()
    _noise(photos / "b.jpg", seed=1)
    _noise(photos / "c.jpg", seed=2)
    with pytest.raises(SceneError, match=r"spatial matching needs EXIF GPS in every photo; 3 have none: a.jpg, b.jpg, c.jpg"):
        scene_from_images(photos, out, FromImagesOptions(matcher="spatial"))
    with pytest.raises(ValueError, match=r"from-images: seed must be >= 0"):  # COLMAP's "random": no repeat
        FromImagesOptions(seed=-1)
    with pytest.raises(SceneError, match=r"photos: no two photos could be matched"):
        scene_from_images(photos, out, FromImagesOptions(**FAST))
    assert not out.exists() and _leftovers(tmp_path) == []
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(SceneError, match=r"scene: exists and is not empty \(pass --overwrite"):
        scene_from_images(photos, out)
    assert (out / "keep.txt").read_text() == "mine"
    with pytest.raises(SceneError, match=r"inside the photos' folder .*photos: give a folder outside it"):
        scene_from_images(photos, photos / "scene")  # a rerun would take its images for photos
    assert not (photos / "scene").exists()


def test_too_few_registered_says_which(survey: tuple[list, list], tmp_path: Path) -> None:
    cameras, images = survey
    keep = [0, 1, 3, 4]  # four overlapping views ...
    write_photos(tmp_path / "photos", [cameras[i] for i in keep], [images[i] for i in keep], gps=False)
    for k in range(5):  # ... and five that match nothing
        _noise(tmp_path / "photos" / f"noise_{k}.jpg", seed=10 + k)
    with pytest.raises(SceneError, match=r"only \d of 9 photos registered \(at least 5 needed\)") as error:
        scene_from_images(tmp_path / "photos", tmp_path / "scene", FromImagesOptions(**FAST))
    registered, not_registered = str(error.value).split(": registered ")[1].split("; not registered ")
    registered_names, missing_names = registered.split(", "), not_registered.split(", ")
    assert all(n.startswith("DJI_") for n in registered_names)  # which: the views, never the noise
    assert {f"noise_{k}.jpg" for k in range(5)} <= set(missing_names)
    assert sorted(registered_names + missing_names) == sorted(p.name for p in (tmp_path / "photos").iterdir())
    assert not (tmp_path / "scene").exists() and _leftovers(tmp_path) == []


def test_exif_gps_reads_back(tmp_path: Path) -> None:
    for lat, lon, alt in ((46.8426, -91.9945, 190.25), (-33.9, 151.2, -12.5)):
        path = tmp_path / "p.jpg"
        Image.new("RGB", (8, 8)).save(path, exif=exif_bytes((lat, lon, alt)))
        fix = read_gps(path)
        assert fix is not None
        assert fix.latitude == pytest.approx(lat, abs=1e-8) and fix.longitude == pytest.approx(lon, abs=1e-8)
        assert fix.altitude == pytest.approx(alt, abs=1e-6)
    Image.new("RGB", (8, 8)).save(path, exif=exif_bytes(None))
    assert read_gps(path) is None
    Image.new("RGB", (8, 8)).save(tmp_path / "q.png")
    assert read_gps(tmp_path / "q.png") is None


def test_enu_matches_pycolmap() -> None:
    enu = np.array([[0.0, 0.0, 0.0], [120.0, -40.0, 3.0], [-800.0, 950.0, -20.0]])
    fixes = [GpsFix(*row) for row in gps_of(enu)]
    np.testing.assert_allclose(to_enu(fixes, GpsFix(*REF)), enu, atol=1e-4)
