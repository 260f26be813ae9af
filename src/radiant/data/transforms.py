"""nerfstudio / instant-ngp ``transforms.json`` reader.

``transform_matrix`` is camera-to-world with OpenGL camera axes (x right, y up, z back).
Our cameras are world-to-camera with OpenCV axes (x right, y down, z forward), so

    c2w_cv = c2w_gl · diag(1, -1, -1, 1),   viewmat = c2w_cv⁻¹.

The world frame is the file's own (nerfstudio's ``applied_transform``, instant-ngp's
``scale``/``offset`` are not applied: points in ``ply_file_path`` share the file's frame).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from radiant.data._common import IMAGE_EXTENSIONS, image_size, intrinsics_matrix, make_camera, read_points_ply
from radiant.data.camera import Camera
from radiant.data.errors import SceneError

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplying a camera-to-world matrix by this flips the camera's y and z axes."""
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
UNSUPPORTED_MODELS = ("OPENCV_FISHEYE", "EQUIRECTANGULAR", "FISHEYE")


def opengl_c2w_to_viewmat(c2w: np.ndarray) -> np.ndarray:  # [4, 4] -> [4, 4]
    """World-to-camera (OpenCV) from camera-to-world (OpenGL)."""
    return np.linalg.inv(np.asarray(c2w, dtype=np.float64) @ GL_TO_CV)


def viewmat_to_opengl_c2w(viewmat: np.ndarray) -> np.ndarray:  # [4, 4] -> [4, 4]
    """Inverse of :func:`opengl_c2w_to_viewmat` (what a transforms.json writer stores)."""
    return np.linalg.inv(np.asarray(viewmat, dtype=np.float64)) @ GL_TO_CV


def _number(src: Path, where: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(src, f"{where} is not a number: {value!r}") from None
    if not math.isfinite(x):
        raise SceneError(src, f"{where} is not finite: {value!r}")
    return x


def _view_angle(src: Path, where: str, value: Any) -> float:
    """A field of view in radians, strictly between 0 and pi (0 was a division by zero)."""
    x = _number(src, where, value)
    if not 0.0 < x < math.pi:
        raise SceneError(src, f"{where} must be a field of view in radians, between 0 and pi (got {value!r})")
    return x


def _resolve_image(json_dir: Path, file_path: str) -> Path:
    p = (json_dir / file_path).resolve()
    if p.is_file() or p.suffix:
        return p
    # instant-ngp's Blender scenes list "./train/r_0" without the extension
    for ext in IMAGE_EXTENSIONS:
        if p.with_suffix(ext).is_file():
            return p.with_suffix(ext)
    return p


def read_transforms(json_path: Path) -> tuple[list[Camera], Path, np.ndarray, np.ndarray, frozenset[str] | None]:
    """Cameras, image folder, points, colours and the file's test split (None if it names none).

    Camera names are the image paths relative to the deepest folder holding all images, so a
    nerfstudio export of a COLMAP scene (``images/frame_00000.png``) gives the same names
    (``frame_00000.png``) as the COLMAP model.
    """
    try:
        meta = json.loads(json_path.read_text())
    except FileNotFoundError:
        raise SceneError(json_path, "file is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SceneError(json_path, f"not a readable JSON file ({e})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list):
        raise SceneError(json_path, "expected an object with a 'frames' list")
    if str(meta.get("camera_model", "OPENCV")).upper() in UNSUPPORTED_MODELS:
        raise SceneError(json_path, f"camera_model {meta['camera_model']} is not a pinhole model")
    json_dir = json_path.parent

    entries: list[tuple[Path, np.ndarray, np.ndarray, int, int]] = []  # image path, K, viewmat, w, h
    for i, frame in enumerate(meta["frames"]):
        where = f"frames[{i}]"
        if not isinstance(frame, dict) or "file_path" not in frame or "transform_matrix" not in frame:
            raise SceneError(json_path, f"{where} needs 'file_path' and 'transform_matrix'")

        def get(key: str, frame: dict[str, Any] = frame) -> Any:
            return frame.get(key, meta.get(key))

        for key in DISTORTION_KEYS:
            if get(key) is not None and _number(json_path, f"{where}.{key}", get(key)) != 0.0:
                raise SceneError(json_path, f"{where} has non-zero distortion {key}={get(key)}; Radiant renders "
                                 "pinhole cameras only: undistort the images first")
        if not isinstance(frame["file_path"], str) or not frame["file_path"].strip():
            raise SceneError(json_path, f"{where}.file_path must be an image path (got {frame['file_path']!r})")
        img_path = _resolve_image(json_dir, frame["file_path"])
        if not img_path.is_file():  # named here with its frame, not as one of the folder's missing images
            raise SceneError(json_path, f"{where}.file_path {frame['file_path']!r}: no image file at {img_path}")
        if get("w") is not None and get("h") is not None:
            w, h = int(_number(json_path, f"{where}.w", get("w"))), int(_number(json_path, f"{where}.h", get("h")))
        else:
            w, h = image_size(img_path)  # instant-ngp files may omit the size
        if get("fl_x") is not None:
            fx = _number(json_path, f"{where}.fl_x", get("fl_x"))
            fy = _number(json_path, f"{where}.fl_y", get("fl_y")) if get("fl_y") is not None else fx
        elif get("camera_angle_x") is not None:
            fx = 0.5 * w / math.tan(0.5 * _view_angle(json_path, f"{where}.camera_angle_x", get("camera_angle_x")))
            if get("camera_angle_y") is not None:
                fy = 0.5 * h / math.tan(0.5 * _view_angle(json_path, f"{where}.camera_angle_y", get("camera_angle_y")))
            else:
                fy = fx
        else:
            raise SceneError(json_path, f"{where}: no focal length (fl_x or camera_angle_x)")
        cx = _number(json_path, f"{where}.cx", get("cx")) if get("cx") is not None else w / 2.0
        cy = _number(json_path, f"{where}.cy", get("cy")) if get("cy") is not None else h / 2.0
        try:
            M = np.asarray(frame["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise SceneError(json_path, f"{where}.transform_matrix is not a numeric matrix") from None
        if M.shape == (3, 4):
            M = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
        if M.shape != (4, 4):
            raise SceneError(json_path, f"{where}.transform_matrix has shape {M.shape}, expected 4x4")
        if not np.all(np.isfinite(M)):
            raise SceneError(json_path, f"{where} ({frame['file_path']}) has a non-finite transform_matrix")
        try:
            V = opengl_c2w_to_viewmat(M)
        except np.linalg.LinAlgError:
            raise SceneError(json_path, f"{where}.transform_matrix is singular") from None
        entries.append((img_path, intrinsics_matrix(fx, fy, cx, cy), V, w, h))
    if not entries:
        raise SceneError(json_path, "scene has no frames")

    image_dir = _common_parent([e[0] for e in entries])
    cameras = [make_camera(json_path, e[0].relative_to(image_dir).as_posix(), e[1], e[2], e[3], e[4]) for e in entries]

    points = np.zeros((0, 3), np.float32)
    colors = np.zeros((0, 3), np.uint8)
    if meta.get("ply_file_path"):
        points, colors = read_points_ply(json_dir / str(meta["ply_file_path"]))

    test: frozenset[str] | None = None
    listed = meta.get("test_filenames") or meta.get("val_filenames")
    if listed:
        by_path = {(image_dir / c.name): c.name for c in cameras}
        names = set()
        for fp in listed:
            p = _resolve_image(json_dir, str(fp))
            if p not in by_path:
                raise SceneError(json_path, f"test/val filename {fp!r} is not one of the frames")
            names.add(by_path[p])
        test = frozenset(names)
    return cameras, image_dir, points, colors, test


def _common_parent(paths: list[Path]) -> Path:
    """Deepest folder that contains every path."""
    parents = [p.parent for p in paths]
    common = parents[0]
    for p in parents[1:]:
        while not p.is_relative_to(common):
            common = common.parent
    return common
