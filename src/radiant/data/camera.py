"""A pinhole camera: intrinsics, world-to-camera pose (OpenCV/COLMAP), image size, image name."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Camera:
    """One view of a scene.

    ``viewmat`` maps world to camera coordinates in the OpenCV convention
    (x right, y down, z forward), as COLMAP stores it. ``K`` is the 3×3 pinhole matrix
    for an image of ``width`` × ``height`` pixels whose pixel (i, j) centre sits at
    (j + 0.5, i + 0.5).
    """

    name: str
    """Image file name relative to the scene's image folder (also the camera's id)."""
    K: np.ndarray = field(repr=False)  # [3, 3] float64
    viewmat: np.ndarray = field(repr=False)  # [4, 4] float64, world -> camera
    width: int = 0
    height: int = 0

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        V = np.asarray(self.viewmat, dtype=np.float64)
        if K.shape != (3, 3) or V.shape != (4, 4):
            raise ValueError(f"camera {self.name!r}: K must be 3x3 and viewmat 4x4")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(V))):
            raise ValueError(f"camera {self.name!r}: non-finite intrinsics or pose")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: image size must be positive, got {self.width}x{self.height}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"camera {self.name!r}: focal lengths must be positive")
        R = V[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise ValueError(f"camera {self.name!r}: pose rotation is not a proper rotation matrix")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "viewmat", V)

    @property
    def R(self) -> np.ndarray:  # [3, 3] world -> camera rotation
        return self.viewmat[:3, :3]

    @property
    def t(self) -> np.ndarray:  # [3]
        return self.viewmat[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates [3]: ``-Rᵀ t``."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction (camera +z) in world coordinates [3]."""
        return self.R[2].copy()

    def in_view(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which world points [N, 3] the camera sees (in front of it, projecting inside its image,
        borders included) [N] bool, and their depths along its axis [N]."""
        pc = np.asarray(points, dtype=np.float64) @ self.R.T + self.t
        z = pc[:, 2]
        front = z > 1e-9
        uv = pc[:, :2] / np.where(front, z, 1.0)[:, None] @ self.K[:2, :2].T + self.K[:2, 2]
        seen = front & (uv[:, 0] >= 0) & (uv[:, 0] <= self.width) & (uv[:, 1] >= 0) & (uv[:, 1] <= self.height)
        return seen, z

    def scaled(self, factor: float) -> Camera:
        """This camera for an image resized by ``factor`` (0.25 = quarter size).

        Sizes round like image resizing does (``round(w * factor)``); intrinsics scale
        by the actual size ratio so pixel centres stay consistent.
        """
        if factor <= 0:
            raise ValueError(f"scale factor must be positive, got {factor}")
        w = max(1, int(round(self.width * factor)))
        h = max(1, int(round(self.height * factor)))
        K = self.K.copy()
        K[0] *= w / self.width
        K[1] *= h / self.height
        return Camera(self.name, K, self.viewmat.copy(), w, h)
