"""COLMAP model reader (binary or text, through pycolmap) -> cameras and coloured sparse points.

COLMAP stores world-to-camera poses in the OpenCV convention, which is ours, so poses are
taken as they are: ``viewmat = [R | t]`` of ``image.cam_from_world()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from radiant._atomic import atomic_directory
from radiant.data._common import make_camera
from radiant.data.camera import Camera
from radiant.data.colmap_binary import check_binary_model
from radiant.data.colmap_text import check_text_model
from radiant.data.errors import SceneError

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
"""Models we render exactly."""
DISTORTED_PINHOLE_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
"""Pinhole models with a distortion polynomial: read here only when every distortion term is 0
(``load_scene`` first undistorts a model where one is not, :mod:`radiant.data.undistort`)."""
MODEL_FILES = ("cameras", "images", "points3D")


def find_model_dir(root: Path) -> Path | None:
    """The COLMAP model folder of a scene: ``sparse/0``, ``sparse`` or the root itself,
    whichever first holds ``cameras`` + ``images`` files (``.bin`` or ``.txt``)."""
    for cand in (root / "sparse" / "0", root / "sparse", root):
        for ext in (".bin", ".txt"):
            if all((cand / f"{f}{ext}").is_file() for f in ("cameras", "images")):
                return cand
    return None


def model_format(model_dir: Path) -> str:
    """"bin" or "txt" (binary wins when both are present, as in pycolmap)."""
    return "bin" if (model_dir / "cameras.bin").is_file() else "txt"


def read_reconstruction(model_dir: Path):  # -> pycolmap.Reconstruction
    """``pycolmap.Reconstruction(model_dir)``, checked first: a text model line by line
    (:mod:`radiant.data.colmap_text`: the error names the file, line and image), a binary one record
    by record (:mod:`radiant.data.colmap_binary`); what pycolmap still refuses (an inconsistency
    between files) is explained by line where the text checks can, else reported with pycolmap's
    message. Raises :class:`SceneError` naming the file."""
    import pycolmap

    ext = model_format(model_dir)
    if not (model_dir / f"points3D.{ext}").is_file():
        raise SceneError(model_dir / f"points3D.{ext}", "COLMAP points file is missing")
    if ext == "txt":
        check_text_model(model_dir)
    else:
        check_binary_model(model_dir)
    try:
        return pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap turns its C++ check failures into ValueError/IndexError/MemoryError
        if ext == "txt":
            check_text_model(model_dir, tracks=True)  # raises with the line when a track is the cause
        raise SceneError(model_dir, f"unreadable or inconsistent COLMAP {ext} model ({type(e).__name__}: {e})") from None


def read_colmap_model(model_dir: Path) -> tuple[list[Camera], np.ndarray, np.ndarray]:
    """Cameras (registered images only), points [P, 3] f32 and colours [P, 3] u8 of a COLMAP model.

    Raises :class:`SceneError` for an unreadable or inconsistent model, a camera model we cannot
    render, non-finite poses or points; the files are read by :func:`read_reconstruction`.
    """
    ext = model_format(model_dir)
    rec = read_reconstruction(model_dir)
    cam_file = model_dir / f"cameras.{ext}"
    img_file = model_dir / f"images.{ext}"
    intrinsics: dict[int, tuple[np.ndarray, int, int]] = {}
    for cam_id, cam in rec.cameras.items():
        model = cam.model.name
        params = np.asarray(cam.params, dtype=np.float64)
        if not np.all(np.isfinite(params)):
            raise SceneError(cam_file, f"camera {cam_id} has non-finite parameters {params.tolist()}")
        if model in DISTORTED_PINHOLE_MODELS:
            dist = params[list(cam.extra_params_idxs())]
            if np.any(np.abs(dist) > 0.0):
                raise SceneError(
                    cam_file,
                    f"camera {cam_id} is {model} with non-zero distortion {dist.tolist()}; Radiant renders "
                    "pinhole cameras only: load the scene with radiant.data.load_scene, which undistorts "
                    "it (radiant.data.undistort), or undistort the images first (colmap image_undistorter)",
                )
        elif model not in PINHOLE_MODELS:
            raise SceneError(
                cam_file,
                f"camera {cam_id} uses the {model} model; Radiant renders pinhole cameras only "
                f"({', '.join(PINHOLE_MODELS)}; {', '.join(DISTORTED_PINHOLE_MODELS)} are undistorted on load)",
            )
        intrinsics[int(cam_id)] = (np.asarray(cam.calibration_matrix(), dtype=np.float64), int(cam.width), int(cam.height))

    cameras: list[Camera] = []
    for image in rec.images.values():
        if not image.has_pose:  # an unregistered image has no pose to train on
            continue
        if int(image.camera_id) not in intrinsics:
            raise SceneError(img_file, f"image {image.name!r} refers to camera {image.camera_id}, which does not exist")
        K, w, h = intrinsics[int(image.camera_id)]
        V = np.eye(4)
        V[:3, :4] = np.asarray(image.cam_from_world().matrix(), dtype=np.float64)
        cameras.append(make_camera(img_file, image.name, K, V, w, h))

    n = len(rec.points3D)
    pts = np.zeros((n, 3), np.float32)
    cols = np.zeros((n, 3), np.uint8)
    for i, p in enumerate(rec.points3D.values()):
        pts[i] = p.xyz
        cols[i] = p.color
    if not np.all(np.isfinite(pts)):
        raise SceneError(model_dir / f"points3D.{ext}", "sparse points contain non-finite coordinates")
    return cameras, pts, cols


def write_colmap_model(
    model_dir: Path,
    cameras: Sequence[Camera],
    points: np.ndarray | None = None,  # [P, 3]
    colors: np.ndarray | None = None,  # [P, 3] u8
    *,
    observations: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    binary: bool = False,
) -> Path:
    """Write cameras and points as a COLMAP model (``.txt``, or ``.bin`` with ``binary=True``) and
    return ``model_dir``.

    Images get ids 1, 2, ... in name order, with one PINHOLE COLMAP camera per distinct
    intrinsics (numbered in the same order). ``observations``, when given, holds per entry of
    ``cameras`` its 2-D keypoints and the point each one sees: ``(xy [k, 2], point index [k])``
    with pixel centres at +0.5 as in COLMAP; a point's track is every keypoint that sees it.
    Without them points have empty tracks. The model is written into a temporary folder that
    replaces ``model_dir`` only once complete (``radiant._atomic.atomic_directory``).
    """
    import pycolmap

    pts = np.zeros((0, 3)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if colors is None:
        cols = np.zeros((len(pts), 3), np.uint8)
    else:
        cols = np.asarray(colors, np.uint8).reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"write_colmap_model: {len(pts)} points but {len(cols)} colours")
    if observations is not None and len(observations) != len(cameras):
        raise ValueError(f"write_colmap_model: {len(cameras)} cameras but {len(observations)} observation lists")

    rec = pycolmap.Reconstruction()
    cam_ids: dict[tuple[float, float, float, float, int, int], int] = {}
    order = sorted(range(len(cameras)), key=lambda i: cameras[i].name)
    tracks: dict[int, list[tuple[int, int]]] = {}  # point index -> (image id, keypoint index)
    for image_id, i in enumerate(order, start=1):
        cam = cameras[i]
        key = (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], cam.width, cam.height)
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            rec.add_camera_with_trivial_rig(
                pycolmap.Camera(model="PINHOLE", width=cam.width, height=cam.height,
                                params=list(key[:4]), camera_id=cam_ids[key]))
        if observations is None:
            image = pycolmap.Image(name=cam.name, camera_id=cam_ids[key], image_id=image_id)
        else:
            xy, point_ids = (np.asarray(a) for a in observations[i])
            if xy.reshape(-1, 2).shape[0] != point_ids.reshape(-1).shape[0]:
                raise ValueError(f"write_colmap_model: image {cam.name!r} has {len(xy)} keypoints "
                                 f"but {len(point_ids)} point indices")
            if point_ids.size and (point_ids.min() < 0 or point_ids.max() >= len(pts)):
                raise ValueError(f"write_colmap_model: image {cam.name!r} observes a point index outside "
                                 f"[0, {len(pts)})")
            image = pycolmap.Image(name=cam.name, camera_id=cam_ids[key], image_id=image_id,
                                   keypoints=np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2))
            for j, pid in enumerate(point_ids.reshape(-1)):
                tracks.setdefault(int(pid), []).append((image_id, j))
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(cam.viewmat[:3, :4]))
    for pid in range(len(pts)):
        track = pycolmap.Track()
        for image_id, keypoint in tracks.get(pid, []):
            track.add_element(image_id, keypoint)
        rec.add_point3D(pts[pid], track, cols[pid])
    model_dir = Path(model_dir)
    with atomic_directory(model_dir) as tmp:
        (rec.write_binary if binary else rec.write_text)(str(tmp))
    return model_dir
