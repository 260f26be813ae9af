"""The synthetic scene extended by a new survey east of it (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from radiant.data import load_scene
from radiant.data.synth import SyntheticWorld, make_synthetic_scene
from radiant.data.synth.extend import extend_synthetic_scene, extend_world
from radiant.data.synth.raycast import render
from radiant.plan.geometry import scene_bounds


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("ext")
    base = make_synthetic_scene(root / "base", seed=1, cameras=24, width=48, height=36, points=1500, supersample=1)
    return base, extend_synthetic_scene(base, root / "extended", fraction=0.5)


def test_base_cameras_images_and_test_views_unchanged(pair: tuple[Path, Path]) -> None:
    base, ext = pair
    sb, se = load_scene(base), load_scene(ext)
    assert len(se.cameras) == len(sb.cameras) + 12
    for cam in sb.cameras:
        new = se.camera(cam.name)
        np.testing.assert_array_equal(new.K, cam.K)
        np.testing.assert_allclose(new.viewmat, cam.viewmat, atol=1e-9)
        assert (ext / "images" / cam.name).read_bytes() == (base / "images" / cam.name).read_bytes()
    assert sb.test_names < se.test_names
    new_names = {c.name for c in se.cameras} - {c.name for c in sb.cameras}
    assert se.test_names & new_names, "the new part has held-out views too"


def test_new_cameras_stand_east_outside_the_old_bounds(pair: tuple[Path, Path]) -> None:
    base, ext = pair
    sb, se = load_scene(base), load_scene(ext)
    old_xy = sb.ground_xy(sb.train_cameras)
    minx, miny, maxx, maxy = scene_bounds(old_xy)
    new = [c for c in se.cameras if c.name not in set(sb.names)]
    new_xy = se.ground_xy(new)
    assert new_xy[:, 0].min() > maxx
    meta = json.loads((ext / "scene.json").read_text())
    assert meta["extension"]["fraction"] == 0.5 and len(meta["extension"]["new_cameras"]) == 12


def test_extended_world_keeps_what_old_views_see_and_adds_town(pair: tuple[Path, Path]) -> None:
    base, ext = pair
    sb, se = load_scene(base), load_scene(ext)
    world0 = SyntheticWorld.generate(1, 50.0)
    world = extend_world(world0, sb.cameras, [c for c in se.cameras if c.name not in set(sb.names)])
    assert len(world.buildings) > len(world0.buildings), "the town extends over the new ground"
    assert all(b.center[0] > world.town_x0 for b in world.buildings[len(world0.buildings):])
    cam = sb.cameras[-1]
    img, _ = render(world, cam, supersample=1)
    old = np.asarray(Image.open(base / "images" / cam.name).convert("RGB"))
    np.testing.assert_array_equal(np.round(img * 255.0).astype(np.uint8), old)


def test_bad_extension_inputs_are_clear_errors(pair: tuple[Path, Path], tmp_path: Path) -> None:
    base, ext = pair
    with pytest.raises(ValueError, match="fraction"):
        extend_synthetic_scene(base, tmp_path / "x", fraction=0.0)
    with pytest.raises(ValueError, match="not an extension"):
        extend_synthetic_scene(ext, tmp_path / "y")
    with pytest.raises(ValueError, match="not a synthetic scene \\(no scene.json"):
        extend_synthetic_scene(tmp_path, tmp_path / "z")
    with pytest.raises(ValueError, match="no such scene folder"):
        extend_synthetic_scene(tmp_path / "missing", tmp_path / "z")
    with pytest.raises(ValueError, match="is inside BASE .*which the extension leaves unchanged"):
        extend_synthetic_scene(base, base / "grown")
    assert not (base / "grown").exists()
    with pytest.raises(ValueError, match="all held out as test views: no new training image"):
        extend_synthetic_scene(base, tmp_path / "w", fraction=0.01)  # one new camera, a test view
    assert not (tmp_path / "w").exists()
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    mine = tmp_path / "mine"  # somebody's folder is never emptied (it was replaced by the scene)
    mine.mkdir()
    (mine / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="not empty and holds no synthetic scene to replace"):
        extend_synthetic_scene(base, mine)
    assert [p.name for p in mine.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("change, message", [
    (lambda m: m.pop("survey"), r"survey: missing"),
    (lambda m: m.pop("seed"), r"seed: must be an integer"),
    (lambda m: m.pop("bounds"), r"bounds\.min: must be \[x, y, z\]"),
    (lambda m: m["survey"].update(tilt_deg=None), r"survey\.tilt_deg: must be a finite number"),
    (lambda m: m.update(supersample=0), r"supersample: must be an integer >= 1"),
    (lambda m: m.update(extent="big"), r"extent: must be a finite number \(got 'big'\)"),
    (lambda m: m.update(width=-4), r"width: must be an integer >= 1"),
    (lambda m: m.update(generator_version=99), r"generator_version: is 99"),
])
def test_a_damaged_base_scene_json_is_named(pair: tuple[Path, Path], tmp_path: Path, change, message: str) -> None:
    """Each was a KeyError, TypeError or ZeroDivisionError traceback, or was copied into the new scene."""
    import shutil

    base, _ext = pair
    bad = tmp_path / "bad"
    shutil.copytree(base, bad)
    meta = json.loads((bad / "scene.json").read_text())
    change(meta)
    (bad / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=rf"bad/scene\.json: {message}"):
        extend_synthetic_scene(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    (bad / "scene.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"BASE must be a synthetic scene"):
        extend_synthetic_scene(bad, tmp_path / "out")
    with pytest.raises(ValueError, match=r"--extend-of .*scene\.json: is a file; give the scene's folder"):
        extend_synthetic_scene(bad / "scene.json", tmp_path / "out")


def test_a_denser_new_test_split_keeps_bases_views(pair: tuple[Path, Path], tmp_path: Path) -> None:
    base, ext8 = pair
    ext4 = extend_synthetic_scene(base, tmp_path / "every4", fraction=0.5, test_every=4)
    sb, s8, s4 = load_scene(base), load_scene(ext8), load_scene(ext4)
    new = {c.name for c in s4.cameras} - {c.name for c in sb.cameras}
    assert {c.name for c in s4.cameras} == {c.name for c in s8.cameras}
    assert s4.test_names - new == sb.test_names  # BASE's test views, and no more of its cameras
    assert len(s4.test_names & new) > len(s8.test_names & new)
    assert json.loads((ext4 / "scene.json").read_text())["extension"]["test_every"] == 4
    with pytest.raises(ValueError, match="every must be >= 1"):
        extend_synthetic_scene(base, tmp_path / "bad", test_every=0)


def test_test_between_adds_test_only_views_and_changes_no_training_view(pair: tuple[Path, Path],
                                                                         tmp_path: Path) -> None:
    """``test_between``: views halfway along each new line, all held out, none seeding a sparse
    point; every training camera, image and point of the plain extension is the same."""
    base, plain = pair
    between = extend_synthetic_scene(base, tmp_path / "between", fraction=0.5, test_between=True)
    sp, sw = load_scene(plain), load_scene(between)
    extra = [c for c in sw.cameras if c.name not in set(sp.names)]
    meta = json.loads((between / "scene.json").read_text())["extension"]
    assert [c.name for c in extra] == meta["test_between"] and len(extra) >= 4
    assert {c.name for c in extra} <= sw.test_names and sw.test_names - {c.name for c in extra} == sp.test_names
    assert [c.name for c in sw.train_cameras] == [c.name for c in sp.train_cameras]
    for cam in sp.cameras:
        assert (between / "images" / cam.name).read_bytes() == (plain / "images" / cam.name).read_bytes()
    np.testing.assert_array_equal(sw.points, sp.points)  # no point from a test-only view
    # each stands between two cameras of one line: its centre is the mean of two new centres
    new = [c for c in sp.cameras if c.name in set(meta["new_cameras"])]
    centres = np.array([c.center for c in new])
    for cam in extra:
        d = np.linalg.norm(centres - cam.center, axis=1)
        a, b = np.argsort(d)[:2]
        np.testing.assert_allclose(0.5 * (centres[a] + centres[b]), cam.center, atol=1e-9)
        assert (between / "images" / cam.name).is_file()


def test_cli_extends_with_test_between(pair: tuple[Path, Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    base, _ = pair
    out = tmp_path / "cli-ext"
    assert main(["scene", "synth", "--extend-of", str(base), "--out", str(out), "--test-between", "--quiet"]) == 0
    assert "wrote extended synthetic scene" in capsys.readouterr().out
    assert json.loads((out / "scene.json").read_text())["extension"]["test_between"]
    # what an extension takes from BASE is not an option of it
    assert main(["scene", "synth", "--extend-of", str(base), "--out", str(tmp_path / "x"), "--cameras", "50",
                 "--width", "64"]) == 2
    assert "--cameras, --width: an extension takes these from BASE's scene.json" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
