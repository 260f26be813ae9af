"""A 3DGS model as the arrays viser's Gaussian-splat renderer takes.

viser draws each Gaussian from its centre, its 3D covariance, one RGB colour and an opacity
(``SceneApi.add_gaussian_splats``), so the view-dependent SH bands beyond the DC term are
dropped: colours are the model's DC colour, as seen from every direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from radiant.gaussians import SH_C0, GaussianModel

Float32Array = npt.NDArray[np.float32]


@dataclass(frozen=True)
class SplatArrays:
    """N Gaussians in viser's terms, all float32."""

    centers: Float32Array  # [N, 3] world positions
    covariances: Float32Array  # [N, 3, 3] R diag(s²) Rᵀ
    rgbs: Float32Array  # [N, 3] DC colour in [0, 1]
    opacities: Float32Array  # [N, 1] in [0, 1]

    def __len__(self) -> int:
        return int(self.centers.shape[0])


def quaternion_matrices(wxyz: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
    """Rotation matrices [N, 3, 3] of quaternions [N, 4] (w first; normalised here, as the
    rasterizer does). A zero quaternion is the identity rotation."""
    q = np.asarray(wxyz, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(norm > 0, q / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def splat_arrays(model: GaussianModel) -> SplatArrays:
    """The centres, covariances, DC colours and opacities of ``model`` (activated, on the CPU)."""
    means = model.means.detach().cpu().numpy().astype(np.float64)
    log_scales = model.scales.detach().cpu().numpy().astype(np.float64)
    rot = quaternion_matrices(model.quats.detach().cpu().numpy())
    variances = np.exp(2.0 * log_scales)  # s² per axis
    covariances = np.einsum("nij,nj,nkj->nik", rot, variances, rot)
    rgbs = np.clip(model.sh0.detach().cpu().numpy().reshape(-1, 3) * SH_C0 + 0.5, 0.0, 1.0)
    logits = model.opacities.detach().cpu().numpy().astype(np.float64).reshape(-1, 1)
    opacities = 0.5 * (1.0 + np.tanh(0.5 * logits))  # the sigmoid, without overflow for large logits
    return SplatArrays(means.astype(np.float32), covariances.astype(np.float32), rgbs.astype(np.float32),
                       opacities.astype(np.float32))


FLOAT16_MAX = 65504.0


def drawable(splats: SplatArrays) -> tuple[SplatArrays, int]:
    """The Gaussians viser can send, and how many were left out: its wire format stores the
    covariance as float16, so a Gaussian with a variance above 65504 (a standard deviation above
    ~256 scene units; in a trained model, a few stray giants) would arrive as infinity."""
    keep = np.abs(splats.covariances).reshape(len(splats), 9).max(axis=1, initial=0.0) <= FLOAT16_MAX
    dropped = int(len(splats) - np.count_nonzero(keep))
    if not dropped:
        return splats, 0
    return SplatArrays(splats.centers[keep], splats.covariances[keep], splats.rgbs[keep],
                       splats.opacities[keep]), dropped
