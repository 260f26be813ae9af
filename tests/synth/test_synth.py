"""The synthetic aerial scene: determinism, geometry of the points, overlap, textures, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from radiant.data import Camera, load_scene
from radiant.data.synth import SyntheticWorld, held_out_views, make_synthetic_scene, plan_survey
from radiant.data.synth.raycast import pixel_rays, render, trace
from radiant.data.synth.world import FLAT_ROOF, SKY, TERRAIN

SEED = 3
EXTENT = 20.0  # a small area keeps pixels (~0.8 units at 64x48) close to the default scene's scale


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "scene"
    return make_synthetic_scene(out, seed=SEED, cameras=12, width=64, height=48, points=1200, extent=EXTENT)


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld.generate(SEED, EXTENT)


@pytest.fixture(scope="module")
def world50() -> SyntheticWorld:
    return SyntheticWorld.generate(0, 50.0)


def load_rgb(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255.0


def project(cam: Camera, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pc = pts @ cam.R.T + cam.t
    uv = pc[:, :2] / pc[:, 2:3] * np.array([cam.K[0, 0], cam.K[1, 1]]) + cam.K[:2, 2]
    return uv, pc[:, 2]


def test_layout_and_metadata(scene_dir: Path) -> None:
    meta = json.loads((scene_dir / "scene.json").read_text())
    assert meta["seed"] == SEED and meta["generator"] == "radiant.data.synth"
    assert meta["bounds"]["min"][:2] == [-EXTENT, -EXTENT] and meta["bounds"]["max"][:2] == [EXTENT, EXTENT]
    assert meta["buildings"] >= 1
    scene = load_scene(scene_dir)
    assert len(scene.cameras) == 12
    assert all(c.width == 64 and c.height == 48 for c in scene.cameras)
    assert 1000 <= len(scene.points) <= 1200
    assert np.allclose(scene.up, [0, 0, 1])
    # split.json: every 8th in capture order, but never a flight line's first camera
    survey = plan_survey(12, 64, 48, extent=EXTENT, seed=SEED)
    starts = {c.name for i, c in enumerate(survey.cameras) if i in np.cumsum([0, *survey.per_strip[:-1]])}
    assert scene.test_names == frozenset(held_out_views(survey))
    assert len(scene.test_names) == 2 and not scene.test_names & starts
    assert "img_00000.png" in starts
    # cameras look down from above the whole area
    assert all(c.forward[2] < -0.7 for c in scene.cameras)
    assert scene.centers()[:, 2].min() > meta["bounds"]["max"][2]


def test_tracks_are_written(scene_dir: Path) -> None:
    import pycolmap

    rec = pycolmap.Reconstruction(str(scene_dir / "sparse" / "0"))
    lengths = [p.track.length() for p in rec.points3D.values()]
    assert min(lengths) >= 1 and np.mean(lengths) > 2.0  # seen from several views
    n_obs = sum(sum(1 for p in im.points2D if p.has_point3D()) for im in rec.images.values())
    assert n_obs == sum(lengths)
    # every observation is the exact projection of its point
    for image in list(rec.images.values())[:4]:
        cam = rec.cameras[image.camera_id]
        for p2d in image.points2D:
            xyz = rec.points3D[p2d.point3D_id].xyz
            proj = cam.img_from_cam(image.cam_from_world() * xyz)
            assert np.allclose(proj, p2d.xy, atol=1e-6)


def test_points_land_on_pixels_of_their_colour(scene_dir: Path, world: SyntheticWorld) -> None:
    scene = load_scene(scene_dir)
    pts = scene.points.astype(np.float64)
    cols = scene.point_colors.astype(np.float64) / 255.0
    centre_err = []
    near_err = []
    for cam in scene.cameras:
        img = load_rgb(scene.image_dir / cam.name)
        uv, z = project(cam, pts)
        inside = (
            (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        )
        idx = np.nonzero(inside)[0]
        # occlusion: the ray caster's first hit along the ray to the point must be the point
        o, d = pixel_rays(cam, uv[idx])
        hits = trace(world, o, d)
        dist = np.linalg.norm(pts[idx] - cam.center, axis=1)
        visible = (hits["kind"] != SKY) & (np.abs(hits["t"] - dist) < 1e-3 * dist + 1e-3)
        vi = idx[visible]
        r, c = uv[vi, 1].astype(int), uv[vi, 0].astype(int)
        centre_err.append(np.abs(img[r, c] - cols[vi]).max(axis=1))
        # a pixel averages 2x2 sub-rays over ~0.8 units of texture: allow the 3x3 neighbourhood
        best = np.full(len(vi), np.inf)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr = np.clip(r + dr, 0, cam.height - 1)
                cc = np.clip(c + dc, 0, cam.width - 1)
                best = np.minimum(best, np.abs(img[rr, cc] - cols[vi]).max(axis=1))
        near_err.append(best)
    centre = np.concatenate(centre_err)
    near = np.concatenate(near_err)
    assert len(centre) > 2 * len(pts)  # points are seen from several views, not just their own
    assert np.mean(near < 0.06) > 0.9, np.percentile(near, [50, 90, 99])
    assert np.mean(centre < 0.1) > 0.75, np.percentile(centre, [50, 90, 99])
    assert np.median(centre) < 0.03
    # a wrong pose or colour would fail: the same points against shuffled colours do not match
    rng = np.random.default_rng(0)
    shuffled = cols[rng.permutation(len(cols))]
    assert np.mean(np.abs(shuffled - cols).max(axis=1) < 0.06) < 0.5


def test_points_are_on_visible_surfaces_with_true_colours(world: SyntheticWorld, world50: SyntheticWorld) -> None:
    cam = plan_survey(8, 64, 48, ground_z=world.h_max, seed=1).cameras[5]
    uv = np.array([[10.5, 7.5], [32.5, 24.5], [60.5, 40.5]])
    o, d = pixel_rays(cam, uv)
    hits = trace(world, o, d)
    # the hit is on the surface: these three rays hit the terrain, at its height
    assert np.all(hits["kind"] == TERRAIN), hits["kind"]
    h = world.terrain_height(hits["point"][:, 0], hits["point"][:, 1])
    assert np.allclose(hits["point"][:, 2], h, atol=1e-6)
    # re-casting through the hit point from another direction reaches the same point and colour
    again = trace(world, hits["point"] + np.array([0.0, 0.0, 30.0]), np.tile([0.0, 0.0, -1.0], (3, 1)))
    assert np.allclose(again["t"], 30.0, atol=1e-4)
    assert np.allclose(again["rgb"], hits["rgb"], atol=1e-6)
    # a ray straight down onto a flat roof's centre (the town of the default world) hits that roof at its height
    flat = [(i, b) for i, b in enumerate(world50.buildings) if b.ridge == 0]
    assert flat
    i, b = flat[0]
    top = max(x.z_top + x.ridge for x in world50.buildings) + 20.0
    roof = trace(world50, np.array([[b.center[0], b.center[1], top]]), np.array([[0.0, 0.0, -1.0]]))
    assert roof["kind"][0] == FLAT_ROOF and roof["building"][0] == i
    assert roof["point"][0, 2] == pytest.approx(b.z_top, abs=1e-6)


def test_default_world_has_a_town(world50: SyntheticWorld) -> None:
    assert len(world50.buildings) >= 15
    heights = [b.z_top - b.z_ground for b in world50.buildings]
    assert max(heights) - min(heights) > 4.0
    assert any(b.ridge > 0 for b in world50.buildings) and any(b.ridge == 0 for b in world50.buildings)
    assert all(max(abs(b.center[0]), abs(b.center[1])) < 50.0 for b in world50.buildings)


def view_overlap(world: SyntheticWorld, a: Camera, b: Camera) -> float:
    """The share of a grid of camera ``a``'s pixels whose ground point camera ``b`` sees."""
    w, h = a.width, a.height
    grid = np.stack(np.meshgrid(np.arange(w / 20, w, w / 10), np.arange(h / 20, h, h / 10)), -1).reshape(-1, 2)
    o, d = pixel_rays(a, grid)
    pts = trace(world, o, d)["point"]
    uv, z = project(b, pts)
    return float(np.mean((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < b.width) & (uv[:, 1] >= 0) & (uv[:, 1] < b.height)))


def test_neighbouring_views_overlap_by_more_than_half(world50: SyntheticWorld) -> None:
    world = world50
    survey = plan_survey(200, 160, 120, ground_z=world.h_max, seed=0)
    assert survey.strips >= 2 and sum(survey.per_strip) == 200
    cams = survey.cameras

    def overlap(a: Camera, b: Camera) -> float:
        return view_overlap(world, a, b)

    start = np.cumsum([0] + survey.per_strip)
    along = [overlap(cams[start[s] + j], cams[start[s] + j + 1]) for s in (0, 4) for j in (0, 7, 15)]
    # strips are flown in alternating directions: the across-track neighbour is the view of
    # the next strip whose optical axis meets the ground nearest to this one's
    look = np.stack([c.center + c.forward * (c.center[2] / -c.forward[2]) for c in cams])
    across = []
    for s in (0, 5):
        a = start[s] + 10
        nxt = look[start[s + 1] : start[s + 2]]
        b = start[s + 1] + int(np.argmin(np.linalg.norm(nxt[:, :2] - look[a, :2], axis=1)))
        across.append(overlap(cams[a], cams[b]))
    assert min(along) > 0.5, along
    assert min(across) > 0.5, across


def test_survey_overlap_holds_for_few_cameras(world50: SyntheticWorld) -> None:
    # with few cameras the altitude rises so that neighbours still overlap
    few = plan_survey(12, 64, 48, ground_z=world50.h_max, seed=0)
    many = plan_survey(200, 64, 48, seed=0)
    assert few.altitude > many.altitude
    assert sum(few.per_strip) == 12
    start = np.cumsum([0] + few.per_strip)
    along = [view_overlap(world50, few.cameras[start[s] + j], few.cameras[start[s] + j + 1])
             for s in range(few.strips) for j in range(few.per_strip[s] - 1)]
    assert along and min(along) > 0.5, along


def test_textures_are_not_flat(scene_dir: Path) -> None:
    for name in ("img_00001.png", "img_00006.png", "img_00010.png"):
        img = load_rgb(scene_dir / "images" / name)
        assert img.std() > 0.05
        gy = np.abs(np.diff(img, axis=0)).mean()
        gx = np.abs(np.diff(img, axis=1)).mean()
        assert gx > 0.01 and gy > 0.01
        # no flat single-colour surfaces: almost every 4x4 patch has some variation
        patches = img[: 48 // 4 * 4, : 64 // 4 * 4].reshape(12, 4, 16, 4, 3).transpose(0, 2, 1, 3, 4)
        flat = patches.reshape(12 * 16, -1).std(axis=1) < 1.0 / 255.0
        assert flat.mean() < 0.02


def test_deterministic_and_parallel_identical(tmp_path: Path) -> None:
    kw = dict(seed=7, cameras=4, width=32, height=24, points=200)
    a = make_synthetic_scene(tmp_path / "a", **kw)  # type: ignore[arg-type]
    b = make_synthetic_scene(tmp_path / "b", workers=2, **kw)  # type: ignore[arg-type]
    c = make_synthetic_scene(tmp_path / "c", **{**kw, "seed": 8})  # type: ignore[arg-type]
    for name in sorted(p.name for p in (a / "images").iterdir()):
        assert (a / "images" / name).read_bytes() == (b / "images" / name).read_bytes()
    for f in ("cameras.txt", "images.txt", "points3D.txt"):
        assert (a / "sparse/0" / f).read_text() == (b / "sparse/0" / f).read_text()
    assert (a / "scene.json").read_text() == (b / "scene.json").read_text()
    assert (a / "images/img_00001.png").read_bytes() != (c / "images/img_00001.png").read_bytes()
    # regenerating into the same folder with fewer views leaves no stale images behind
    make_synthetic_scene(c, **{**kw, "cameras": 2})  # type: ignore[arg-type]
    assert sorted(p.name for p in (c / "images").iterdir()) == ["img_00000.png", "img_00001.png"]
    assert len(load_scene(c).cameras) == 2


def test_bounded_memory_bands_give_the_same_image(world: SyntheticWorld) -> None:
    cam = plan_survey(8, 48, 32, ground_z=world.h_max, seed=2).cameras[3]
    whole, depth = render(world, cam)
    banded, depth_b = render(world, cam, max_rays=200)  # two sub-rows per band
    assert np.array_equal(whole, banded) and np.array_equal(depth, depth_b)
    assert np.all(depth > 0)


def test_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least 1 camera"):
        make_synthetic_scene(tmp_path / "x", cameras=0)
    with pytest.raises(ValueError, match="at least 16x16"):
        make_synthetic_scene(tmp_path / "x", cameras=2, width=8, height=8)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        make_synthetic_scene(tmp_path / "x", cameras=2, seed=-1)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        make_synthetic_scene(tmp_path / "file", cameras=2)


def test_cli_writes_a_loadable_binary_scene(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    out = tmp_path / "cli"
    rc = main(
        [
            "scene",
            "synth",
            "--out",
            str(out),
            "--cameras",
            "3",
            "--width",
            "32",
            "--height",
            "24",
            "--binary",
            "--points",
            "90",
            "--workers",
            "1",
            "--seed",
            "2",
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    assert "rendered 3/3 images" in captured.err and "wrote synthetic scene" in captured.out
    assert (out / "sparse/0/points3D.bin").is_file() and not (out / "sparse/0/points3D.txt").exists()
    scene = load_scene(out)
    assert len(scene.cameras) == 3 and len(scene.points) == 90
    capsys.readouterr()
    with pytest.raises(SystemExit) as stopped:
        main(["scene", "synth", "--out", str(out), "--cameras", "0"])
    assert stopped.value.code == 2
    assert "argument --cameras: expected a positive integer, got 0" in capsys.readouterr().err


def test_held_out_views_skip_line_starts_on_the_default_survey() -> None:
    survey = plan_survey(200, 160, 120)  # the default scene's layout
    starts = [int(i) for i in np.cumsum([0, *survey.per_strip[:-1]])]
    names = held_out_views(survey)
    index = {c.name: i for i, c in enumerate(survey.cameras)}
    assert len(names) == 25 and len(set(names)) == 25
    assert not {index[n] for n in names} & set(starts)
    # the plain every-8th rule would have held out line starts; each was replaced by its neighbour
    plain = set(range(0, 200, 8))
    moved = plain & set(starts)
    assert moved and {index[n] for n in names} == (plain - moved) | {i + 1 for i in moved}
    with pytest.raises(ValueError, match="every must be"):
        held_out_views(survey, every=0)


def test_cli_names_the_option_of_a_bad_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from radiant.cli import main

    for option, value, message in (("--points", "-1", "--points must be >= 0, got -1"),
                                   ("--extent", "0", "--extent must be a positive number, got 0.0"),
                                   ("--seed", "-3", "--seed must be >= 0, got -3")):
        assert main(["scene", "synth", "--out", str(tmp_path / "s"), option, value, "--quiet"]) == 2
        assert f"radiant scene: error: {message}" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
