"""The last stage of a device's SfM: triangulated points filtered and coloured from its own images."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from radiant.data import Camera

if TYPE_CHECKING:
    import pycolmap


def bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples [N, 3] in [0, 1] of ``image`` [H, W, 3] (uint8, or float in [0, 1]) at COLMAP
    image coordinates ``xy`` [N, 2].

    COLMAP puts the centre of pixel (row i, column j) at (j + 0.5, i + 0.5), as ``Camera`` does.
    """
    scale = 1.0 / 255.0 if image.dtype == np.uint8 else 1.0
    h, w = image.shape[:2]
    x = np.clip(xy[:, 0] - 0.5, 0.0, w - 1.0)
    y = np.clip(xy[:, 1] - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2) if w > 1 else np.zeros(len(x), np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2) if h > 1 else np.zeros(len(y), np.int64)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    sampled = (
        image[y0, x0] * (1 - fx) * (1 - fy)
        + image[y0, x1] * fx * (1 - fy)
        + image[y1, x0] * (1 - fx) * fy
        + image[y1, x1] * fx * fy
    )
    return np.clip(sampled * scale, 0.0, 1.0)


def filter_and_colour(
    reconstruction: pycolmap.Reconstruction,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    index_of: dict[int, int],  # pycolmap image id -> index into cameras
    *,
    min_track_length: int,
    max_reproj_error: float,
) -> tuple[np.ndarray, np.ndarray]:  # ([P, 3] float32, [P, 3] uint8)
    """Triangulated points that pass the filters, coloured by the mean image colour over their track.

    Kept: finite, seen in >= ``min_track_length`` images, mean reprojection error <= ``max_reproj_error``
    pixels, and at positive depth in every camera of its track.
    """
    keypoints: dict[int, np.ndarray] = {}  # image index -> [K, 2] COLMAP image coordinates
    for image_id, image in reconstruction.images.items():
        xy = [p.xy for p in image.points2D]
        keypoints[index_of[image_id]] = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    xyz_list: list[np.ndarray] = []
    obs_point: list[int] = []  # observation -> candidate point index
    obs_image: list[int] = []  # observation -> image index
    obs_idx: list[int] = []  # observation -> keypoint index in that image
    for point in reconstruction.points3D.values():
        elements = point.track.elements
        if len(elements) < min_track_length or not (point.has_error() and point.error <= max_reproj_error):
            continue
        k = len(xyz_list)
        xyz_list.append(np.asarray(point.xyz, dtype=np.float64))
        for element in elements:
            obs_point.append(k)
            obs_image.append(index_of[element.image_id])
            obs_idx.append(element.point2D_idx)
    if not xyz_list:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    xyz = np.stack(xyz_list)  # [P, 3]
    o_point, o_image, o_idx = (np.asarray(a, dtype=np.int64) for a in (obs_point, obs_image, obs_idx))
    good = np.all(np.isfinite(xyz), axis=1)
    rgb_sum = np.zeros((xyz.shape[0], 3))
    count = np.zeros(xyz.shape[0])
    for i in np.unique(o_image):
        sel = o_image == i
        cam = cameras[i]
        pts = xyz[o_point[sel]]
        depth = pts @ cam.R[2] + cam.t[2]
        np.logical_and.at(good, o_point[sel], depth > 0.0)
        rgb = bilinear(images[i], keypoints[int(i)][o_idx[sel]])
        np.add.at(rgb_sum, o_point[sel], rgb)
        np.add.at(count, o_point[sel], 1.0)
    colors = rgb_sum[good] / count[good, None]
    return xyz[good].astype(np.float32), np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)
