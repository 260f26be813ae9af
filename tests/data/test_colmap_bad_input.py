"""Malformed COLMAP models are reported by file, line and image (text) or by what was being read (binary)."""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from data_scenes import aerial_cameras, scene_points, write_images

from radiant.data import SceneError, load_scene
from radiant.data.colmap import read_colmap_model, write_colmap_model

N_IMAGES, N_POINTS = 4, 12


def _observations() -> list[tuple[np.ndarray, np.ndarray]]:
    """Each image sees every point, keypoint j seeing point j (so tracks are full and consistent)."""
    rng = np.random.default_rng(3)
    return [(rng.uniform(1.0, 29.0, (N_POINTS, 2)), np.arange(N_POINTS)) for _ in range(N_IMAGES)]


def _write_scene(root: Path, *, binary: bool) -> Path:
    """A well-formed scene (4 images with keypoints, 12 points with tracks); returns its model folder."""
    cams = aerial_cameras(N_IMAGES)
    pts, cols = scene_points(N_POINTS)
    write_images(root / "images", cams)
    return write_colmap_model(root / "sparse" / "0", cams, pts, cols, observations=_observations(), binary=binary)


@pytest.fixture(params=["txt", "bin"])
def model(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    return _write_scene(tmp_path, binary=request.param == "bin")


@pytest.fixture
def text_model(tmp_path: Path) -> Path:
    return _write_scene(tmp_path, binary=False)


@pytest.fixture
def binary_model(tmp_path: Path) -> Path:
    return _write_scene(tmp_path, binary=True)


def _edit(path: Path, which: Callable[[list[str]], int], change: Callable[[list[str]], list[str]]) -> int:
    """Replace the fields of one line of ``path`` (``which`` picks its index among all lines) by
    ``change(fields)``; return its 1-based line number."""
    lines = path.read_text().split("\n")
    i = which(lines)
    lines[i] = " ".join(change(lines[i].split()))
    path.write_text("\n".join(lines))
    return i + 1


def _data(k: int) -> Callable[[list[str]], int]:
    """The k-th line that is neither blank nor a comment."""
    return lambda lines: [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")][k]


def _image_line(name: str) -> Callable[[list[str]], int]:
    return lambda lines: next(i for i, ln in enumerate(lines) if ln.endswith(" " + name))


def _set(k: int, value: str) -> Callable[[list[str]], list[str]]:
    return lambda fields: fields[:k] + [value] + fields[k + 1 :]


def _raises(model_dir: Path, pattern: str) -> None:
    with pytest.raises(SceneError, match=pattern):
        read_colmap_model(model_dir)
    with pytest.raises(SceneError, match=pattern):  # and through the public entry point
        load_scene(model_dir.parent.parent)


def test_well_formed_models_pass(model: Path) -> None:
    cams, pts, _ = read_colmap_model(model)
    assert len(cams) == N_IMAGES and len(pts) == N_POINTS


def test_text_spacing_variants_pass(text_model: Path) -> None:
    for f in text_model.iterdir():  # tabs, runs of spaces, CRLF line ends and trailing blanks are fine
        f.write_bytes(f.read_bytes().replace(b" ", b" \t ").replace(b"\n", b"  \r\n"))
    assert len(read_colmap_model(text_model)[0]) == N_IMAGES


# ------------------------------------------------------------------------------------ images.txt
@pytest.mark.parametrize(
    ("field", "value", "problem"),
    [
        (1, "abc", "qw is not a number ('abc')"),
        (4, "nan", "qz is not finite ('nan')"),
        (5, "-inf", "tx is not finite ('-inf')"),
        (6, "1e999", "ty is not finite ('1e999')"),
        (7, "12abc", "tz is not a number ('12abc')"),
        (7, "1_0", "tz is not a number ('1_0')"),
        (8, "one", "CAMERA_ID is not an integer ('one')"),
    ],
)
def test_image_pose_fields(text_model: Path, field: int, value: str, problem: str) -> None:
    line = _edit(text_model / "images.txt", _image_line("img_002.png"), _set(field, value))
    _raises(text_model, rf"sparse/0/images\.txt:{line}: image 'img_002\.png': {re.escape(problem)}$")


def test_image_field_count(text_model: Path) -> None:
    line = _edit(text_model / "images.txt", _image_line("img_001.png"), lambda f: f[:8] + f[9:])
    _raises(text_model, rf"images\.txt:{line}: image 2: expected 10 fields \(IMAGE_ID QW QX QY QZ TX TY TZ "
                        r"CAMERA_ID NAME\), got 9$")


def test_image_name_with_a_space(text_model: Path) -> None:
    line = _edit(text_model / "images.txt", _image_line("img_003.png"), lambda f: [*f, "copy.png"])
    _raises(text_model, rf"images\.txt:{line}: image 4: expected 10 fields .*got 11 \(image names cannot "
                        r"contain spaces\)$")


def test_image_with_a_missing_camera(text_model: Path) -> None:
    # also the frame's camera must agree: with rigs and frames, the message names the frame
    line = _edit(text_model / "images.txt", _image_line("img_002.png"), _set(8, "9"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_002\.png': refers to camera 9, which is not in "
                        r"cameras\.txt$")


def test_image_in_no_frame(text_model: Path) -> None:
    line = _edit(text_model / "images.txt", _image_line("img_000.png"), _set(0, "77"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_000\.png': image id 77 is in no frame of frames\.txt$")


def test_duplicate_image_id_and_name(text_model: Path) -> None:
    path = text_model / "images.txt"
    original = path.read_text()
    first = _image_line("img_000.png")(original.split("\n")) + 1
    line = _edit(path, _image_line("img_001.png"), _set(9, "img_000.png"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_000\.png': the name appears again \(first on line {first}\)$")
    path.write_text(original)
    line = _edit(path, _image_line("img_001.png"), _set(0, "1"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_001\.png': image id 1 appears again \(first on line {first}\)$")


def test_points2d_lines(text_model: Path) -> None:
    path = text_model / "images.txt"
    original = path.read_text()
    kp_line = _image_line("img_001.png")
    line = _edit(path, lambda lines: kp_line(lines) + 1, lambda f: f[:-1])
    _raises(text_model, rf"images\.txt:{line}: image 'img_001\.png': POINTS2D has {3 * N_POINTS - 1} values, not a "
                        r"multiple of 3 \(X Y POINT3D_ID per keypoint\)$")
    path.write_text(original)
    line = _edit(path, lambda lines: kp_line(lines) + 1, _set(3 * 5 + 1, "y?"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_001\.png': keypoint 5 y is not a number \('y\?'\)$")
    path.write_text(original)
    line = _edit(path, lambda lines: kp_line(lines) + 1, _set(3 * 2 + 2, "-2"))
    _raises(text_model, rf"images\.txt:{line}: image 'img_001\.png': keypoint 2 POINT3D_ID must be >= -1, got -2$")
    # the last image's POINTS2D line cut off: the file ends after its image line
    path.write_text(original.rstrip("\n").rsplit("\n", 1)[0] + "\n")
    last = len(path.read_text().split("\n")) - 1
    _raises(text_model, rf"images\.txt:{last}: image 'img_003\.png': the POINTS2D line is missing")


# ----------------------------------------------------------------------------------- cameras.txt
@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (_set(1, "FISHEYE_X"), r"camera 1: unknown camera model 'FISHEYE_X' \(COLMAP's models: SIMPLE_PINHOLE, PINHOLE,"),
        (lambda f: f[:-1], r"camera 1: PINHOLE takes 4 parameters \(fx, fy, cx, cy\), got 3$"),
        (lambda f: [*f, "0.1"], r"camera 1: PINHOLE takes 4 parameters \(fx, fy, cx, cy\), got 5$"),
        (_set(4, "inf"), r"camera 1: fx is not finite \('inf'\)$"),
        (_set(6, "2O"), r"camera 1: cx is not a number \('2O'\)$"),
        # reported against images.txt and the first image of the camera, until session 25
        (_set(4, "0"), r"camera 1: focal length fx must be positive, got 0$"),
        (_set(5, "-380.5"), r"camera 1: focal length fy must be positive, got -380.5$"),
        (_set(3, "0"), r"camera 1: height must be >= 1, got 0$"),
        (lambda f: f[:3], r"expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS\[\], got 3 fields$"),
    ],
)
def test_camera_lines(text_model: Path, change: Callable[[list[str]], list[str]], problem: str) -> None:
    line = _edit(text_model / "cameras.txt", _data(0), change)
    _raises(text_model, rf"sparse/0/cameras\.txt:{line}: {problem}")


def test_duplicate_camera_id(text_model: Path) -> None:
    path = text_model / "cameras.txt"
    lines = path.read_text().rstrip("\n").split("\n")
    first = _data(0)(lines) + 1
    second = _data(1)(lines) + 1
    _edit(path, _data(1), _set(0, "1"))
    _raises(text_model, rf"cameras\.txt:{second}: camera 1: camera id 1 appears again \(first on line {first}\)$")


# ---------------------------------------------------------------------------------- points3D.txt
@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (_set(1, "nan"), r"point 2: x is not finite \('nan'\)$"),
        (_set(3, "zero"), r"point 2: z is not a number \('zero'\)$"),
        (_set(5, "300"), r"point 2: g must be in 0\.\.255, got 300$"),
        (_set(7, "-"), r"point 2: error is not a number \('-'\)$"),
        (lambda f: [*f, "1"], rf"expected POINT3D_ID X Y Z R G B ERROR, then TRACK\[\] as IMAGE_ID POINT2D_IDX pairs, "
                              rf"got {8 + 2 * N_IMAGES + 1} fields$"),
        (lambda f: [*f, "9", "0"], r"point 2: track element 4 names image 9, which is not in images\.txt$"),
        (lambda f: [*f, "3", "99"], rf"point 2: track element 4 names keypoint 99 of image 'img_002\.png', which has "
                                    rf"{N_POINTS} keypoints$"),
        (lambda f: [*f, "3", "5"], r"point 2: track element 4 names keypoint 5 of image 'img_002\.png', which "
                                   r"images\.txt \(line \d+\) assigns to point 6$"),
    ],
)
def test_point_lines(text_model: Path, change: Callable[[list[str]], list[str]], problem: str) -> None:
    line = _edit(text_model / "points3D.txt", _data(1), change)
    _raises(text_model, rf"sparse/0/points3D\.txt:{line}: {problem}")


def test_duplicate_point_id(text_model: Path) -> None:
    path = text_model / "points3D.txt"
    first = _data(0)(path.read_text().split("\n")) + 1
    line = _edit(path, _data(3), _set(0, "1"))
    _raises(text_model, rf"points3D\.txt:{line}: point 1: point id 1 appears again \(first on line {first}\)$")


# ------------------------------------------------------------------------------ rigs and frames
def test_frame_lines(text_model: Path) -> None:
    path = text_model / "frames.txt"
    original = path.read_text()
    line = _edit(path, _data(2), _set(1, "5"))
    _raises(text_model, rf"frames\.txt:{line}: frame 3: refers to rig 5, which is not in rigs\.txt$")
    path.write_text(original)
    line = _edit(path, _data(0), _set(2, "q"))
    _raises(text_model, rf"frames\.txt:{line}: frame 1: qw is not a number \('q'\)$")
    path.write_text(original)
    line = _edit(path, _data(0), lambda f: f[:-1])
    _raises(text_model, rf"frames\.txt:{line}: frame 1: NUM_DATA_IDS is 1, so expected 13 fields, got 12$")


def test_rig_lines(text_model: Path) -> None:
    line = _edit(text_model / "rigs.txt", _data(0), _set(2, "LIDAR"))
    _raises(text_model, rf"rigs\.txt:{line}: rig 1: sensor 1 has unknown type 'LIDAR' \(expected one of "
                        r"\('CAMERA', 'IMU'\)\)$")


def test_binary_file_in_place_of_text(text_model: Path) -> None:
    (text_model / "images.txt").write_bytes(b"\xff\xfe\x00garbage")
    _raises(text_model, r"images\.txt: not a text file")


# ----------------------------------------------------------------------------------------- binary
# byte offsets into the files the fixture writes (4 PINHOLE cameras; 4 images named img_00i.png
# with 12 keypoints each; 12 points with 4-element tracks)
IMAGE_RECORD = 4 + 56 + 4 + len("img_000.png") + 1 + 8 + 24 * N_POINTS
POINT_RECORD = 51 + 8 * N_IMAGES


@pytest.mark.parametrize(
    ("name", "size", "what"),
    [
        ("cameras", 5, "the number of cameras"),
        ("cameras", 8 + 24 + 10, r"the 4 parameters of camera 1 \(PINHOLE, 1 of 4\)"),
        ("rigs", 8 + 3, "rig 1 of 4"),
        ("frames", 8 + 4 + 20, r"the pose of frame 1 \(1 of 4\)"),
        ("images", 5, "the number of images"),
        ("images", 8 + 2, "image 1 of 4"),
        ("images", 8 + 4 + 60 + 5, r"the name of image id 1 \(1 of 4\)"),
        ("images", 8 + IMAGE_RECORD + 100, r"the 12 keypoints of image 'img_001\.png' \(2 of 4\)"),
        ("points3D", 8 + 3 * POINT_RECORD + 20, "point 4 of 12"),
        ("points3D", 8 + 5 * POINT_RECORD + 51 + 9, r"the track \(4 elements\) of point id 6 \(6 of 12\)"),
    ],
)
def test_truncated_binary_names_what_was_read(binary_model: Path, name: str, size: int, what: str) -> None:
    path = binary_model / f"{name}.bin"
    path.write_bytes(path.read_bytes()[:size])
    _raises(binary_model, rf"sparse/0/{name}\.bin: the file ends \(at byte {size}\) inside {what}: truncated\?$")


def test_a_zero_quaternion_is_not_taken_for_the_identity(text_model: Path) -> None:
    """COLMAP's readers make the identity rotation of QW QX QY QZ = 0 0 0 0, silently; a quaternion
    of another wrong length was already refused (as a pose that is not a rotation)."""
    zero = lambda f: f[:1] + ["0", "0", "0", "0"] + f[5:]  # noqa: E731
    line = _edit(text_model / "images.txt", _image_line("img_002.png"), zero)
    _raises(text_model, rf"sparse/0/images\.txt:{line}: image 'img_002\.png': QW QX QY QZ 0 0 0 0 is not a "
                        r"rotation \(its length is 0, not 1\)$")
    line = _edit(text_model / "frames.txt", _data(1), lambda f: f[:2] + ["0", "0", "0", "0"] + f[6:])
    _raises(text_model, rf"frames\.txt:{line}: frame 2: QW QX QY QZ 0 0 0 0 is not a rotation")


def test_a_zero_quaternion_in_a_binary_model_is_not_taken_for_the_identity(binary_model: Path) -> None:
    images = binary_model / "images.bin"
    data = bytearray(images.read_bytes())
    data[8 + 4 : 8 + 4 + 32] = struct.pack("<4d", 0.0, 0.0, 0.0, 0.0)  # image 1's QW QX QY QZ
    images.write_bytes(bytes(data))
    _raises(binary_model, r"sparse/0/images\.bin: the pose of image id 1 \(1 of 4\): QW QX QY QZ 0 0 0 0 is not a "
                          r"rotation")
    frames = binary_model / "frames.bin"
    data = bytearray(frames.read_bytes())
    data[8 + 4 + 4 : 8 + 4 + 4 + 32] = struct.pack("<4d", 0.0, 0.0, 0.0, 1e-9)  # frame 1's, after its rig id
    frames.write_bytes(bytes(data))
    _raises(binary_model, r"frames\.bin: the pose of frame 1 \(1 of 4\): QW QX QY QZ 0 0 0 1e-09 is not a rotation")


def test_a_binary_camera_without_a_positive_focal_length_is_named(binary_model: Path) -> None:
    path = binary_model / "cameras.bin"
    data = bytearray(path.read_bytes())
    data[8 + 24 + 8 : 8 + 24 + 16] = struct.pack("<d", -2.0)  # camera 1's fy
    path.write_bytes(bytes(data))
    _raises(binary_model, r"cameras\.bin: camera 1 \(1 of 4\): focal length fy must be positive, got -2$")


def test_binary_unknown_model_and_trailing_bytes(binary_model: Path) -> None:
    path = binary_model / "cameras.bin"
    original = path.read_bytes()
    path.write_bytes(original[:12] + struct.pack("<i", 99) + original[16:])
    _raises(binary_model, r"cameras\.bin: camera 1 \(1 of 4\) has unknown camera model id 99$")
    path.write_bytes(original + b"\0\0\0")
    _raises(binary_model, r"cameras\.bin: 3 byte\(s\) after the last camera: the file does not end where its counts say$")


def test_a_truncated_images_file_is_named_beside_the_track_that_finds_it(text_model: Path) -> None:
    images = text_model / "images.txt"
    lines = images.read_text().rstrip("\n").split("\n")
    assert any(ln.startswith("# Number of images: 4") for ln in lines)  # pycolmap's writer says it
    images.write_text("\n".join(lines[:-2]) + "\n")  # the last image (its two lines) cut off
    _raises(text_model, r"which is not in images\.txt \(images\.txt holds 3 images where its header says 4: "
                        r"is it truncated\?\)$")
