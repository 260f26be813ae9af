"""Ground-plane coordinates: planning works in 2D on the plane orthogonal to the scene's up.

For an up vector ``u`` the ground basis is two orthonormal vectors ``(e1, e2)`` with
``e1 ⟂ u``, ``e2 = u × e1``; ground coordinates of a point ``p`` are ``(p·e1, p·e2)``.
For ``u = +z`` this is exactly ``(x, y)``.
"""

from __future__ import annotations

import numpy as np


def normalize_up(up: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Return ``up`` as a unit float64 vector [3]; raise ValueError if it is zero or not finite."""
    u = np.asarray(up, dtype=np.float64).reshape(-1)
    if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-12:
        raise ValueError(f"up direction must be a finite non-zero 3-vector, got {up!r}")
    return u / np.linalg.norm(u)


def ground_basis(up: np.ndarray) -> np.ndarray:
    """Orthonormal basis [2, 3] of the plane orthogonal to ``up`` (right-handed with ``up``)."""
    u = normalize_up(up)
    # Start from the world axis least aligned with up, so the basis is stable and,
    # for up = +z, exactly (x, y).
    axis = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = axis - axis.dot(u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2])


def to_ground(points: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Ground coordinates [N, 2] of 3D points [N, 3]."""
    return np.asarray(points, dtype=np.float64) @ ground_basis(up).T


#: The camera centres span a plane only when their spread across it (the second singular value of
#: the centred positions) is at least this many times their spread off it (the third): the fitted
#: normal is then uncertain by about the ratio's inverse, 1/5 rad (11 degrees) at most. A single
#: flight line with a few metres of drift either way (singular values 97.8, 3.3 and 2.3) fits any
#: plane through the line about as well, and its fitted normal was 22 degrees off vertical; six
#: photos of one line of the brighton survey (8.20, 0.33, 0.13, a ratio of 2.5, above the 2.0 this
#: was until session 26) gave a scene 40 degrees off level.
PLANE_SPREAD = 5.0


def estimate_up(centers: np.ndarray, forwards: np.ndarray | None = None) -> np.ndarray:
    """Up for an aerial capture: the normal of the plane fitted to camera centres [N, 3].

    Sign: with viewing directions ``forwards`` [N, 3], the one the cameras look against on
    average (they look down); without, the one with a non-negative z. Where the centres span no
    plane (fewer than 3, or along one line: :data:`PLANE_SPREAD`), up is the direction the cameras
    look against on average, made square to the line, with ``forwards``; +z without.
    """
    c = np.asarray(centers, dtype=np.float64)
    if len(c) < 3:
        return _up_without_plane(None, forwards)
    _, s, vt = np.linalg.svd(c - c.mean(0), full_matrices=False)
    if s[1] < 1e-9 * max(s[0], 1e-12) or s[1] < PLANE_SPREAD * s[2]:  # the plane is undetermined
        return _up_without_plane(vt[0] if s[0] > 0 else None, forwards)
    n = vt[2]
    if forwards is not None:
        mean_forward = np.asarray(forwards, dtype=np.float64).reshape(-1, 3).mean(0)
        if abs(float(mean_forward @ n)) > 1e-12:
            return -n if float(mean_forward @ n) > 0 else n
    return n if n[2] >= 0 else -n


def _up_without_plane(line: np.ndarray | None, forwards: np.ndarray | None) -> np.ndarray:
    """Up where the cameras span no plane: against their mean viewing direction, square to the
    flight ``line`` (a survey line is flown level); +z when that is undetermined too."""
    z = np.array([0.0, 0.0, 1.0])
    if forwards is None:
        return z
    u = -np.asarray(forwards, dtype=np.float64).reshape(-1, 3).mean(0)
    if line is not None:
        u = u - float(u @ line) * line
    norm = float(np.linalg.norm(u))
    return u / norm if norm > 1e-9 else z
