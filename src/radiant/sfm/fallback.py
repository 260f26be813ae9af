"""Fallback initialisation: points sampled inside the union of the camera frusta.

Used when a device's images triangulate too few points (textureless views, a single image,
matching failure). Every camera gets an equal share of the points; each point is a pixel
position drawn uniformly over the image and a depth drawn uniformly in ``[near, far]``
along that pixel's ray, so it is equivalent to sampling the frustum slab
``{z K⁻¹ [u, v, 1]ᵀ : 0 ≤ u ≤ W, 0 ≤ v ≤ H, near ≤ z ≤ far}`` uniformly in (u, v, z).
A point's colour is the image pixel it was drawn from (a camera that sees it).

The depth range comes, in order of preference, from: an explicit ``(near, far)``; the
points that did triangulate (5th to 95th percentile of their depths in the cameras that
see them); the point the cameras' optical axes converge to, where every camera sees it (0.5 ×
nearest to 1.5 × farthest camera distance to it); and last, with no depth cue at all, the spread ``s`` of the camera
centres (``[0.5 s, 2 s]``, ``s = 1`` for a single camera).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from radiant.data import Camera

MIN_POINTS_FOR_DEPTH = 8
"""Triangulated points needed before their depths set the fallback depth range."""


def _points_depth_range(cameras: Sequence[Camera], points: np.ndarray) -> tuple[float, float] | None:
    """5th–95th percentile depth of ``points`` [P, 3] over the cameras that see them (None if too few)."""
    if points.shape[0] < MIN_POINTS_FOR_DEPTH:
        return None
    depths: list[np.ndarray] = []
    for cam in cameras:
        seen, z = cam.in_view(points)
        depths.append(z[seen])
    all_depths = np.concatenate(depths)
    if all_depths.size < MIN_POINTS_FOR_DEPTH:
        return None
    near, far = np.percentile(all_depths, [5.0, 95.0])
    return float(near), float(max(far, near * 1.5))


def _convergence_depth_range(cameras: Sequence[Camera]) -> tuple[float, float] | None:
    """Depth range around the least-squares meeting point of the optical axes (None if ill-posed).

    The meeting point x minimises Σ‖(I − f fᵀ)(x − c)‖² over the cameras' centres c and
    forward directions f; it is ill-posed when the axes are (nearly) parallel.
    """
    if len(cameras) < 2:
        return None
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in cameras:
        f = cam.forward / np.linalg.norm(cam.forward)
        P = np.eye(3) - np.outer(f, f)
        A += P
        b += P @ cam.center
    eigvals = np.linalg.eigvalsh(A / len(cameras))
    if eigvals[0] < 1e-2:  # axes within a few degrees of parallel: no meeting point
        return None
    x = np.linalg.solve(A, b)
    d = np.array([float(cam.forward @ (x - cam.center)) for cam in cameras])
    if not all(bool(cam.in_view(x[None])[0][0]) for cam in cameras):  # (d > 0 included: in front)
        # axes that pass each other without meeting (an aerial survey's serpentine lines) have a
        # least-squares point too, off to the side of the cameras: 3.5-12.5 m deep on every pair of
        # neighbours of a survey flown 40-60 m above its ground, which no camera looks at
        return None
    return 0.5 * float(d.min()), 1.5 * float(d.max())


def _spread_depth_range(cameras: Sequence[Camera]) -> tuple[float, float]:
    centers = np.stack([cam.center for cam in cameras])
    spread = float(np.max(np.linalg.norm(centers[:, None] - centers[None], axis=-1)))
    if spread <= 1e-9:
        spread = 1.0
    return 0.5 * spread, 2.0 * spread


def estimate_depth_range(
    cameras: Sequence[Camera],
    points: np.ndarray | None = None,  # [P, 3]
    depth_range: tuple[float, float] | None = None,
) -> tuple[tuple[float, float], str]:
    """The (near, far) depth range for fallback sampling and a phrase saying where it came from."""
    if depth_range is not None:
        near, far = float(depth_range[0]), float(depth_range[1])
        if not (np.isfinite(near) and np.isfinite(far) and 0 < near < far):
            raise ValueError(f"fallback depth range must satisfy 0 < near < far, got {depth_range!r}")
        return (near, far), "the given depth range"
    if points is not None:
        from_points = _points_depth_range(cameras, points)
        if from_points is not None:
            return from_points, f"the depths of the {points.shape[0]} triangulated points"
    from_axes = _convergence_depth_range(cameras)
    if from_axes is not None:
        return from_axes, "the distance to where the optical axes converge"
    return _spread_depth_range(cameras), "the spread of the camera centres, no depth cue"


def _pixel_colors(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """uint8 colours [N, 3] of the pixels containing image coordinates (u, v) (pixel centres at +0.5)."""
    h, w = image.shape[:2]
    col = np.clip(np.floor(u).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(v).astype(np.int64), 0, h - 1)
    rgb = image[row, col]
    if rgb.dtype == np.uint8:
        return rgb.copy()
    return np.clip(np.rint(rgb.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)


def sample_frusta(
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],  # each [H, W, 3] uint8 or float in [0, 1]
    n_points: int,
    depth_range: tuple[float, float],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:  # ([n_points, 3] float32, [n_points, 3] uint8)
    """``n_points`` points drawn in the cameras' frusta between the depths ``depth_range``."""
    near, far = depth_range
    assert 0 < near < far and len(cameras) == len(images) and len(cameras) > 0
    counts = np.full(len(cameras), n_points // len(cameras), dtype=np.int64)
    counts[: n_points % len(cameras)] += 1
    points: list[np.ndarray] = []
    colors: list[np.ndarray] = []
    for cam, image, count in zip(cameras, images, counts, strict=True):
        if count == 0:
            continue
        u = rng.uniform(0.0, cam.width, count)
        v = rng.uniform(0.0, cam.height, count)
        z = rng.uniform(near, far, count)
        rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(cam.K).T  # [n, 3], z = 1
        pc = rays * z[:, None]
        points.append((pc - cam.t) @ cam.R)  # world = Rᵀ (pc − t), row-vector form
        colors.append(_pixel_colors(image, u, v))
    if not points:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    return np.concatenate(points).astype(np.float32), np.concatenate(colors)
