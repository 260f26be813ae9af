"""Scene readers: COLMAP (binary, text), transforms.json, Mega-NeRF; splits; up; bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import torch
from data_scenes import H, W, aerial_cameras, scene_points, write_colmap_scene, write_images
from PIL import Image
from plyfile import PlyData, PlyElement

from radiant.data import Camera, SceneError, detect_layout, load_scene
from radiant.data.colmap import read_colmap_model

REPO = Path(__file__).resolve().parents[2]


def assert_same_cameras(got: list[Camera], want: list[Camera], atol: float = 1e-9) -> None:
    assert [c.name for c in got] == sorted(c.name for c in want)
    by_name = {c.name: c for c in want}
    for c in got:
        w = by_name[c.name]
        assert (c.width, c.height) == (w.width, w.height)
        np.testing.assert_allclose(c.K, w.K, atol=atol, rtol=0)
        np.testing.assert_allclose(c.viewmat, w.viewmat, atol=atol, rtol=0)


# --------------------------------------------------------------------------- COLMAP
@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip(tmp_path: Path, binary: bool) -> None:
    cams = aerial_cameras(12)
    pts, cols = scene_points(40)
    write_colmap_scene(tmp_path, cams, binary=binary, points=(pts, cols))
    assert (tmp_path / "sparse/0" / ("cameras.bin" if binary else "cameras.txt")).is_file()
    scene = load_scene(tmp_path)
    assert detect_layout(tmp_path) == "colmap"
    assert_same_cameras(scene.cameras, cams, atol=1e-9)
    # point order is pycolmap's; compare as sets of rows
    got = np.concatenate([scene.points, scene.point_colors.astype(np.float32)], 1)
    want = np.concatenate([pts, cols.astype(np.float32)], 1)
    np.testing.assert_array_equal(got[np.lexsort(got.T)], want[np.lexsort(want.T)])
    assert scene.point_colors.dtype == np.uint8
    np.testing.assert_array_equal(scene.up, [0, 0, 1])
    names = sorted(c.name for c in cams)
    assert scene.test_names == {names[0], names[8]}
    assert scene.image_dir == tmp_path / "images"


def test_colmap_model_in_sparse_without_0(tmp_path: Path) -> None:
    cams = aerial_cameras(3)
    write_colmap_scene(tmp_path, cams)
    (tmp_path / "sparse/0").rename(tmp_path / "sparse_tmp")
    shutil.rmtree(tmp_path / "sparse")
    (tmp_path / "sparse_tmp").rename(tmp_path / "sparse")
    assert_same_cameras(load_scene(tmp_path).cameras, cams)


def _rewrite_camera_model(model_dir: Path, model: str, params: list[float]) -> None:
    rec = pycolmap.Reconstruction(str(model_dir))
    for cam_id in list(rec.cameras.keys()):
        cam = rec.cameras[cam_id]
        new = pycolmap.Camera(model=model, width=cam.width, height=cam.height, params=params, camera_id=cam_id)
        rec.cameras[cam_id] = new
    rec.write_text(str(model_dir))


def test_colmap_camera_models(tmp_path: Path) -> None:
    cams = aerial_cameras(2)
    write_colmap_scene(tmp_path, cams)
    model_dir = tmp_path / "sparse/0"
    _rewrite_camera_model(model_dir, "SIMPLE_PINHOLE", [33.0, 20.0, 15.0])
    K = load_scene(tmp_path).cameras[0].K
    np.testing.assert_array_equal(K, [[33, 0, 20], [0, 33, 15], [0, 0, 1]])
    _rewrite_camera_model(model_dir, "OPENCV", [33.0, 34.0, 20.0, 15.0, 0.0, 0.0, 0.0, 0.0])
    K = load_scene(tmp_path).cameras[0].K  # zero distortion is a pinhole camera
    np.testing.assert_array_equal(K, [[33, 0, 20], [0, 34, 15], [0, 0, 1]])
    _rewrite_camera_model(model_dir, "SIMPLE_RADIAL", [33.0, 20.0, 15.0, 0.01])
    with pytest.raises(SceneError, match=r"cameras\.txt.*SIMPLE_RADIAL with non-zero distortion"):
        read_colmap_model(model_dir)  # the reader alone refuses; load_scene undistorts (test_undistort.py)
    _rewrite_camera_model(model_dir, "OPENCV_FISHEYE", [33.0, 34.0, 20.0, 15.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(SceneError, match="OPENCV_FISHEYE model"):
        load_scene(tmp_path)


def test_split_files(tmp_path: Path) -> None:
    cams = aerial_cameras(10)
    write_colmap_scene(tmp_path, cams)
    assert len(load_scene(tmp_path, test_every=0).test_names) == 0
    assert load_scene(tmp_path, test_every=3).test_names == {"img_000.png", "img_003.png", "img_006.png",
                                                             "img_009.png"}
    (tmp_path / "test.txt").write_text("# held out\nimg_002.png\n\nimg_005.png\n")
    assert load_scene(tmp_path).test_names == {"img_002.png", "img_005.png"}
    (tmp_path / "split.json").write_text(json.dumps({"test": ["img_007.png"]}))  # split.json wins
    assert load_scene(tmp_path).test_names == {"img_007.png"}
    (tmp_path / "split.json").write_text(json.dumps({"test": ["nope.png"]}))
    with pytest.raises(SceneError, match=r"split\.json.*nope\.png"):
        load_scene(tmp_path)
    (tmp_path / "split.json").write_text("{not json")
    with pytest.raises(SceneError, match=r"split\.json"):
        load_scene(tmp_path)


def test_up_options(tmp_path: Path) -> None:
    # the capture is rotated so that the true up is -y: only "estimate" (or an explicit up) finds it
    Q = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # world z -> -y
    Q4 = np.eye(4)
    Q4[:3, :3] = Q
    cams = [Camera(c.name, c.K, c.viewmat @ Q4.T, c.width, c.height) for c in aerial_cameras(12)]
    write_colmap_scene(tmp_path, cams)
    np.testing.assert_array_equal(load_scene(tmp_path).up, [0, 0, 1])
    est = load_scene(tmp_path, up="estimate").up
    assert est @ np.array([0, -1.0, 0]) > 0.99
    np.testing.assert_array_equal(load_scene(tmp_path, up="-y").up, [0, -1, 0])
    np.testing.assert_allclose(load_scene(tmp_path, up=(0, 0, 2)).up, [0, 0, 1])
    np.testing.assert_allclose(load_scene(tmp_path, up="1,0,0").up, [1, 0, 0])
    with pytest.raises(ValueError, match="up"):
        load_scene(tmp_path, up="sideways")
    with pytest.raises(ValueError, match="up"):
        load_scene(tmp_path, up=(0, 0, 0))


# --------------------------------------------------------------------- transforms.json
def _gl_c2w(center: np.ndarray, target: np.ndarray, world_up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """OpenGL camera-to-world built by hand: columns right, up, back (camera looks along -z)."""
    back = np.asarray(center, float) - target
    back /= np.linalg.norm(back)
    right = np.cross(world_up, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = right, up, back, center
    return M


def test_transforms_json_conventions(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    frames, expect = [], {}
    (tmp_path / "imgs").mkdir()
    for i in range(9):
        center = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 8.0])
        target = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0])
        name = f"f{i}.png"
        Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(tmp_path / "imgs" / name)
        frames.append({"file_path": f"imgs/f{i}" if i == 0 else f"./imgs/{name}",  # no extension (instant-ngp)
                       "transform_matrix": _gl_c2w(center, target).tolist()})
        expect[name] = (center, target)
    frames[1]["fl_x"] = 50.0  # per-frame intrinsics override the top level
    frames[1]["fl_y"] = 51.0
    meta = {"fl_x": 40.0, "fl_y": 41.0, "cx": 19.5, "cy": 15.5, "w": W, "h": H, "k1": 0.0,
            "frames": frames, "test_filenames": ["imgs/f3.png"]}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    scene = load_scene(tmp_path)
    assert detect_layout(tmp_path) == "transforms"
    assert scene.image_dir == (tmp_path / "imgs").resolve()
    assert scene.test_names == {"f3.png"}
    for cam in scene.cameras:
        center, target = expect[cam.name]
        np.testing.assert_allclose(cam.center, center, atol=1e-9)
        np.testing.assert_allclose(cam.forward, (target - center) / np.linalg.norm(target - center), atol=1e-12)
        # the target projects to the principal point; a point "above" it (world +y) lands above it
        for p, sign in ((target, 0), (target + np.array([0, 0.5, 0]), -1)):
            x = cam.K @ (cam.R @ p + cam.t)
            v = x[1] / x[2]
            if sign == 0:
                np.testing.assert_allclose(x[:2] / x[2], [19.5, 15.5], atol=1e-9)
            else:
                assert v < 15.5
    f1 = scene.camera("f1.png").K
    assert (f1[0, 0], f1[1, 1]) == (50.0, 51.0)
    assert scene.camera("f2.png").K[0, 0] == 40.0
    # the json file itself may be given
    assert load_scene(tmp_path / "transforms.json").names == scene.names


def test_transforms_camera_angle_and_points(tmp_path: Path) -> None:
    cams = aerial_cameras(3)
    write_images(tmp_path / "images", cams)
    frames = [{"file_path": f"images/{c.name}",
               "transform_matrix": (np.linalg.inv(c.viewmat) @ np.diag([1, -1, -1, 1])).tolist()} for c in cams]
    (tmp_path / "transforms.json").write_text(json.dumps({"camera_angle_x": 1.2, "frames": frames}))
    pts, cols = scene_points(7)
    v = np.empty(7, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, k in enumerate("xyz"):
        v[k] = pts[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        v[k] = cols[:, i]
    PlyData([PlyElement.describe(v, "vertex")]).write(str(tmp_path / "pc.ply"))
    meta = json.loads((tmp_path / "transforms.json").read_text())
    meta["ply_file_path"] = "pc.ply"
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    scene = load_scene(tmp_path)
    fx = 0.5 * W / math.tan(0.6)
    for cam, want in zip(scene.cameras, cams, strict=True):
        np.testing.assert_allclose(cam.K, [[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1]])  # size from the image
        np.testing.assert_allclose(cam.viewmat, want.viewmat, atol=1e-9)
    np.testing.assert_array_equal(scene.points, pts)
    np.testing.assert_array_equal(scene.point_colors, cols)


def test_transforms_bad_input(tmp_path: Path) -> None:
    cams = aerial_cameras(2)
    write_images(tmp_path / "images", cams)
    good = {"fl_x": 40.0, "w": W, "h": H, "frames": [
        {"file_path": f"images/{c.name}", "transform_matrix": np.linalg.inv(c.viewmat).tolist()} for c in cams]}
    path = tmp_path / "transforms.json"

    def bad(meta: object, pattern: str) -> None:
        path.write_text(meta if isinstance(meta, str) else json.dumps(meta))
        with pytest.raises(SceneError, match=pattern) as info:
            load_scene(tmp_path, layout="transforms")
        assert str(path) in str(info.value)

    bad("{broken", "not a readable JSON")
    bad({"frames": []}, "no frames")
    m = json.loads(json.dumps(good))
    m["frames"][1]["transform_matrix"][0][3] = float("nan")
    bad(json.dumps(m), "non-finite transform_matrix")  # json writes NaN, which readers accept
    m = json.loads(json.dumps(good))
    m["k1"] = 0.1
    bad(m, "non-zero distortion k1")
    m = json.loads(json.dumps(good))
    del m["fl_x"]
    bad(m, "no focal length")
    m = json.loads(json.dumps(good))
    m["frames"][1]["file_path"] = 5
    bad(m, r"frames\[1\]\.file_path must be an image path \(got 5\)")
    m["frames"][1]["file_path"] = "images/nowhere.png"
    bad(m, r"frames\[1\]\.file_path 'images/nowhere.png': no image file at .*nowhere\.png")
    m = json.loads(json.dumps(good))
    del m["fl_x"]
    for angle in (0, -0.5, 3.5):  # 0 divided by zero, until session 25
        m["camera_angle_x"] = angle
        bad(m, rf"frames\[0\]\.camera_angle_x must be a field of view in radians, between 0 and pi \(got {angle}\)")
    m = json.loads(json.dumps(good))
    m["frames"][0]["transform_matrix"][0][0] = 3.0  # scaled rotation: not a rigid pose
    bad(m, "proper rotation")
    m = json.loads(json.dumps(good))
    m["ply_file_path"] = "missing.ply"
    with pytest.raises(SceneError, match=r"missing\.ply.*missing"):
        path.write_text(json.dumps(m))
        load_scene(tmp_path)


# --------------------------------------------------------------------------- Mega-NeRF
RDF_TO_DRB = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])


def _meganerf_metadata(cam: Camera, origin: np.ndarray, scale: float) -> dict:
    """What Mega-NeRF's scripts/colmap_to_mega_nerf.py stores for a COLMAP camera (re-derived here)."""
    c2w = np.linalg.inv(cam.viewmat)
    rot = RDF_TO_DRB @ c2w[:3, :3] @ np.linalg.inv(RDF_TO_DRB)
    pos = (RDF_TO_DRB @ c2w[:3, 3] - origin) / scale
    drb = np.concatenate([rot, pos[:, None]], 1)
    stored = np.concatenate([drb[:, 1:2], -drb[:, :1], drb[:, 2:4]], 1)
    return {"H": cam.height, "W": cam.width, "c2w": torch.tensor(stored, dtype=torch.float32),
            "intrinsics": torch.tensor([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]], dtype=torch.float32),
            "distortion": torch.tensor([0.02, 0, 0, 0], dtype=torch.float32)}


def _write_meganerf(root: Path, cams: list[Camera], origin: np.ndarray, scale: float, n_val: int = 2) -> dict:
    torch.save({"origin_drb": torch.tensor(origin, dtype=torch.float32), "pose_scale_factor": scale},
               root / "coordinates.pt")
    names = {}
    for i, cam in enumerate(cams):
        split = "val" if i < n_val else "train"
        (root / split / "metadata").mkdir(parents=True, exist_ok=True)
        (root / split / "rgbs").mkdir(parents=True, exist_ok=True)
        torch.save(_meganerf_metadata(cam, origin, scale), root / split / "metadata" / f"{i:06d}.pt")
        ext = "jpg" if i % 2 else "png"
        Image.fromarray(np.zeros((cam.height, cam.width, 3), np.uint8)).save(root / split / "rgbs" / f"{i:06d}.{ext}")
        names[cam.name] = f"{split}/rgbs/{i:06d}.{ext}"
    return names


def test_meganerf_round_trip(tmp_path: Path) -> None:
    # an aerial capture in a COLMAP-style world whose y axis points down (gravity along +y)
    Q = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # z-up world -> y-down world
    Q4 = np.eye(4)
    Q4[:3, :3] = Q
    cams = [Camera(c.name, c.K, c.viewmat @ Q4.T, c.width, c.height) for c in aerial_cameras(10)]
    origin, scale = np.array([-10.0, 1.5, -0.5]), 37.5
    names = _write_meganerf(tmp_path, cams, origin, scale)
    scene = load_scene(tmp_path)
    assert detect_layout(tmp_path) == "meganerf"
    # expected: the same cameras in Mega-NeRF's (de-normalised) down-right-back world, p_drb = M p
    M4 = np.eye(4)
    M4[:3, :3] = RDF_TO_DRB
    for cam in cams:
        got = scene.camera(names[cam.name])
        np.testing.assert_allclose(got.viewmat, cam.viewmat @ M4.T, atol=2e-5)
        np.testing.assert_allclose(got.K, cam.K, atol=1e-5)
        np.testing.assert_allclose(got.center, RDF_TO_DRB @ cam.center, atol=1e-4)
    np.testing.assert_array_equal(scene.up, [-1, 0, 0])
    assert scene.test_names == {n for n in scene.names if n.startswith("val/")} and len(scene.test_names) == 2
    # altitude along up is ~10 for every camera, and the cameras look down
    alt = scene.centers() @ scene.up
    assert np.all(np.abs(alt - alt.mean()) < 1.0)
    assert all(c.forward @ scene.up < -0.5 for c in scene.cameras)
    assert load_scene(tmp_path, up="estimate").up @ scene.up > 0.99
    assert len(scene.points) == 0


def test_meganerf_without_val_uses_default_split(tmp_path: Path) -> None:
    names = _write_meganerf(tmp_path, aerial_cameras(9), np.zeros(3), 1.0, n_val=0)
    assert not (tmp_path / "val").exists()
    assert load_scene(tmp_path).test_names == {names["img_000.png"], names["img_008.png"]}


def test_meganerf_bad_input(tmp_path: Path) -> None:
    cams = aerial_cameras(3)
    _write_meganerf(tmp_path, cams, np.zeros(3), 10.0, n_val=1)
    (tmp_path / "coordinates.pt").rename(tmp_path / "coords.bak")
    with pytest.raises(SceneError, match=r"coordinates\.pt: file is missing"):
        load_scene(tmp_path)
    (tmp_path / "coords.bak").rename(tmp_path / "coordinates.pt")
    meta_path = tmp_path / "train/metadata/000001.pt"
    meta = torch.load(meta_path, weights_only=True)
    meta["c2w"][0, 3] = float("inf")
    torch.save(meta, meta_path)
    with pytest.raises(SceneError, match=r"000001\.pt.*'c2w' contains non-finite"):
        load_scene(tmp_path)
    meta["c2w"][0, 3] = 0.0
    del meta["intrinsics"]
    torch.save(meta, meta_path)
    with pytest.raises(SceneError, match=r"000001\.pt.*lacks 'intrinsics'"):
        load_scene(tmp_path)
    torch.save(_meganerf_metadata(cams[1], np.zeros(3), 10.0), meta_path)
    (tmp_path / "train/rgbs/000001.jpg").unlink()
    with pytest.raises(SceneError, match=r"000001\.jpg.*missing"):
        load_scene(tmp_path)
    meta_path.write_bytes(b"garbage")
    with pytest.raises(SceneError, match=r"000001\.pt.*not a readable torch file"):
        load_scene(tmp_path)


# ------------------------------------------------------------------------ bad input
def test_missing_scene_and_unknown_layout(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(tmp_path / "nowhere")
    with pytest.raises(SceneError, match="no scene found"):
        load_scene(tmp_path)
    with pytest.raises(ValueError, match="layout"):
        load_scene(tmp_path, layout="blender")


def test_colmap_missing_points_file(tmp_path: Path) -> None:
    write_colmap_scene(tmp_path, aerial_cameras(2))
    (tmp_path / "sparse/0/points3D.txt").unlink()
    with pytest.raises(SceneError, match=r"points3D\.txt: COLMAP points file is missing"):
        load_scene(tmp_path)


def test_colmap_image_with_missing_camera(tmp_path: Path) -> None:
    cams = aerial_cameras(3)
    cams[1] = Camera(cams[1].name, np.diag([99.0, 99.0, 1.0]) + np.array([[0, 0, 20], [0, 0, 15], [0, 0, 0]]),
                     cams[1].viewmat, W, H)
    write_colmap_scene(tmp_path, cams)
    model = tmp_path / "sparse/0"
    for f in ("rigs.txt", "frames.txt"):  # a pre-rig (COLMAP < 3.12) model
        (model / f).unlink()
    lines = (model / "images.txt").read_text().splitlines()
    fixed = [" ".join(ln.split()[:8] + ["7"] + ln.split()[9:]) if ln.endswith(cams[1].name) else ln for ln in lines]
    (model / "images.txt").write_text("\n".join(fixed) + "\n")
    with pytest.raises(SceneError, match=r"sparse/0/images\.txt:7: image 'img_001\.png': refers to camera 7, "
                                         r"which is not in cameras\.txt$"):
        load_scene(tmp_path)


def test_colmap_point_track_with_bad_image_id(tmp_path: Path) -> None:
    write_colmap_scene(tmp_path, aerial_cameras(2))
    with open(tmp_path / "sparse/0/points3D.txt", "a") as f:
        f.write("999 0 0 0 10 20 30 0.5 77 0\n")
    with pytest.raises(SceneError, match=r"points3D\.txt:54: point 999: track element 0 names image 77, which is "
                                         r"not in images\.txt$"):
        load_scene(tmp_path)


def test_colmap_truncated_binary(tmp_path: Path) -> None:
    write_colmap_scene(tmp_path, aerial_cameras(4), binary=True)
    f = tmp_path / "sparse/0/images.bin"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(SceneError, match=r"images\.bin: the file ends \(at byte 172\) inside the number of keypoints of image "
                                         r"'img_001\.png' \(2 of 4\): truncated\?$"):
        load_scene(tmp_path)


def test_colmap_garbage_text(tmp_path: Path) -> None:
    write_colmap_scene(tmp_path, aerial_cameras(2))
    (tmp_path / "sparse/0/cameras.txt").write_text("1 PINHOLE forty 30 30 30 20 15\n")
    with pytest.raises(SceneError, match=r"cameras\.txt:1: camera 1: width is not an integer \('forty'\)$"):
        load_scene(tmp_path)


def test_colmap_non_finite_pose(tmp_path: Path) -> None:
    write_colmap_scene(tmp_path, aerial_cameras(3), binary=True)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse/0"))
    frame = rec.frames[next(iter(rec.frames.keys()))]
    pose = np.eye(4)[:3].copy()
    pose[0, 3] = np.nan
    frame.rig_from_world = pycolmap.Rigid3d(pose)
    rec.write_binary(str(tmp_path / "sparse/0"))
    with pytest.raises(SceneError, match=r"images\.bin: image 'img_\d+\.png' has a non-finite pose"):
        load_scene(tmp_path)


def test_colmap_non_finite_text_is_rejected(tmp_path: Path) -> None:
    # COLMAP's text parser itself refuses "nan"; the line check says where
    write_colmap_scene(tmp_path, aerial_cameras(3))
    p = tmp_path / "sparse/0/frames.txt"  # COLMAP >= 3.12 keeps poses in frames (rig_from_world)
    lines = p.read_text().splitlines()
    row = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    parts = lines[row].split()
    parts[6] = "nan"  # TX
    lines[row] = " ".join(parts)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(SceneError, match=rf"frames\.txt:{row + 1}: frame 1: tx is not finite \('nan'\)$"):
        load_scene(tmp_path)


def test_missing_and_wrong_size_images(tmp_path: Path) -> None:
    cams = aerial_cameras(9)
    write_colmap_scene(tmp_path, cams)
    (tmp_path / "images" / cams[4].name).unlink()
    with pytest.raises(SceneError, match=r"images: 1 image file\(s\) missing: \['img_004.png'\]"):
        load_scene(tmp_path)
    Image.fromarray(np.zeros((H + 1, W, 3), np.uint8)).save(tmp_path / "images" / cams[4].name)
    with pytest.raises(SceneError, match=rf"img_004\.png: image is {W}x{H + 1} but its camera says {W}x{H}"):
        load_scene(tmp_path)
    (tmp_path / "images" / cams[4].name).write_bytes(b"not a png")
    with pytest.raises(SceneError, match=r"img_004\.png: not a readable image"):
        load_scene(tmp_path)
    shutil.rmtree(tmp_path / "images")
    with pytest.raises(SceneError, match="image folder is missing"):
        load_scene(tmp_path)


def test_image_names_cannot_escape_the_image_folder(tmp_path: Path) -> None:
    cams = aerial_cameras(2)
    write_colmap_scene(tmp_path, cams)
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(tmp_path / "outside.png")
    images_txt = tmp_path / "sparse/0/images.txt"
    images_txt.write_text(images_txt.read_text().replace(cams[0].name, "../outside.png"))
    with pytest.raises(SceneError, match=r"'\.\./outside\.png' is not a path inside the image folder"):
        load_scene(tmp_path)


def test_empty_scene(tmp_path: Path) -> None:
    model = tmp_path / "sparse/0"
    model.mkdir(parents=True)
    pycolmap.Reconstruction().write_text(str(model))
    (tmp_path / "images").mkdir()
    with pytest.raises(SceneError, match="no cameras"):
        load_scene(tmp_path)


# ------------------------------------------------------------- shared benchmark scene
def _shared_scene(name: str) -> Path | None:
    for base in (REPO / "../shared/data", REPO / "shared/data"):
        if (base / name).is_dir():
            return (base / name).resolve()
    return None


@pytest.mark.skipif(_shared_scene("bench-synth48") is None, reason="shared/data/bench-synth48 not present")
def test_bench_synth48_colmap_matches_transforms() -> None:
    root = _shared_scene("bench-synth48")
    assert root is not None
    colmap = load_scene(root, layout="colmap")
    nerfstudio = load_scene(root, layout="transforms")
    assert len(colmap.cameras) == 48 and colmap.names == nerfstudio.names
    assert_same_cameras(nerfstudio.cameras, colmap.cameras, atol=1e-5)
    assert colmap.test_names == nerfstudio.test_names
    assert len(colmap.points) == len(nerfstudio.points) == 5000
    a = np.concatenate([colmap.points, colmap.point_colors], 1)
    b = np.concatenate([nerfstudio.points, nerfstudio.point_colors], 1)
    np.testing.assert_allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-5)


def test_estimate_up_signed_by_viewing_direction() -> None:
    from radiant.data import estimate_up

    cams = aerial_cameras(12)  # above z=0, looking down
    centers = np.stack([c.center for c in cams])
    forwards = np.stack([c.forward for c in cams])
    assert estimate_up(centers, forwards) @ [0, 0, 1] > 0.99
    # the same capture in a world whose up is -z: only the viewing directions tell the sign
    flip = np.diag([1.0, -1.0, -1.0])
    assert estimate_up(centers @ flip.T) @ [0, 0, 1] > 0.99  # z-sign rule: wrong here
    assert estimate_up(centers @ flip.T, forwards @ flip.T) @ [0, 0, -1] > 0.99
