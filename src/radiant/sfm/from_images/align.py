"""The frame of the survey's model: GPS east-north-up metres where the photos say, else up estimated.

SfM leaves a model in an arbitrary frame (position, rotation and scale). With GPS the camera
centres are mapped onto the photos' east-north-up positions by the least-squares similarity
(Umeyama 1991: scale, rotation, translation), so the model is in metres, +z is up and x is east.
Without GPS (or with fixes on one line, which leave the roll about that line open) the model is
rotated so the up of :func:`radiant.data.ground.estimate_up` (the normal of the plane through the
camera centres, on the side the cameras look away from: right for aerial surveys) becomes +z and
the centres' mean the origin; its scale stays SfM's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radiant.data.ground import estimate_up

MIN_GPS_IMAGES = 3
COLLINEAR_RATIO = 0.02
"""GPS positions whose second principal spread is below this fraction of the first are a line."""


@dataclass(frozen=True)
class Similarity:
    """``x -> scale · R x + t``."""

    scale: float
    R: np.ndarray  # [3, 3]
    t: np.ndarray  # [3]

    def apply(self, points: np.ndarray) -> np.ndarray:  # [N, 3] -> [N, 3]
        return self.scale * np.asarray(points, np.float64) @ self.R.T + self.t

    def matrix(self) -> np.ndarray:  # [3, 4] as pycolmap.Sim3d takes it
        return np.hstack([self.scale * self.R, self.t[:, None]])


def umeyama(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """The similarity minimising ``sum |s R src_i + t - dst_i|²`` (Umeyama 1991), src/dst [N, 3], N ≥ 3."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    var_s = float(np.mean(np.sum(xs * xs, axis=1)))
    scale = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 0 else 1.0
    return Similarity(scale, R, mu_d - scale * R @ mu_s)


def is_collinear(points: np.ndarray) -> bool:
    """Whether ``points`` [N, 3] lie (nearly) on one line, or are fewer than 3."""
    p = np.asarray(points, np.float64)
    if len(p) < MIN_GPS_IMAGES:
        return True
    s = np.linalg.svd(p - p.mean(0), compute_uv=False)
    return bool(s[0] <= 0 or s[1] < COLLINEAR_RATIO * s[0])


@dataclass(frozen=True)
class GpsAlignment:
    transform: Similarity
    residuals: np.ndarray  # [N] metres, |aligned centre - GPS position|

    def summary(self) -> dict[str, float]:
        return {"scale": self.transform.scale, "residual_rms_m": float(np.sqrt(np.mean(self.residuals ** 2))),
                "residual_median_m": float(np.median(self.residuals)), "residual_max_m": float(self.residuals.max())}


def align_to_gps(centers: np.ndarray, enu: np.ndarray) -> GpsAlignment:
    """The similarity from SfM camera centres [N, 3] to their GPS east-north-up positions [N, 3]."""
    T = umeyama(centers, enu)
    return GpsAlignment(T, np.linalg.norm(T.apply(centers) - enu, axis=1))


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation [3, 3] taking unit vector ``up`` to +z (the smallest one; a half turn about x for -z)."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    c = float(u @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def level_by_estimated_up(centers: np.ndarray, forwards: np.ndarray) -> Similarity:
    """The rigid motion putting the estimated up (:func:`estimate_up`) on +z and the centres' mean at 0."""
    R = rotation_to_z(estimate_up(centers, forwards))
    return Similarity(1.0, R, -R @ np.asarray(centers, np.float64).mean(0))
