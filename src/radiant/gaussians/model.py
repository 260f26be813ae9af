"""The 3DGS model: a set of anisotropic Gaussians with SH colour.

Field names and storage follow gsplat's parameter dict (so ``gsplat.strategy`` works on
:meth:`GaussianModel.as_params`): ``scales`` are log-scales, ``opacities`` are logits,
``quats`` are w-first (unit after normalisation), ``sh0`` [N, 1, 3] is the DC band and
``shN`` [N, (d+1)²-1, 3] the rest, for SH degree d.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

SH_C0 = 0.28209479177387814
"""Y_0^0: colour = SH_C0 · sh0 + 0.5 for degree 0."""

PARAM_NAMES = ("means", "scales", "quats", "opacities", "sh0", "shN")


def rgb_to_sh0(rgb: Tensor) -> Tensor:
    """DC coefficient giving colour ``rgb`` in [0, 1]: inverse of ``SH_C0 * c + 0.5``."""
    return (rgb - 0.5) / SH_C0


def sh0_to_rgb(sh0: Tensor) -> Tensor:
    return sh0 * SH_C0 + 0.5


def num_sh_bases(degree: int) -> int:
    return (degree + 1) ** 2


def sh_degree_from_bases(n_bases: int) -> int:
    """SH degree d with (d+1)² == n_bases; ValueError if n_bases is not a square 1, 4, 9 or 16."""
    for d in range(4):
        if num_sh_bases(d) == n_bases:
            return d
    raise ValueError(f"{n_bases} SH coefficients per channel is not (d+1)^2 for a degree d in 0..3")


@dataclass
class GaussianModel:
    """N Gaussians; every field is a float32 tensor with N rows on one device."""

    means: Tensor  # [N, 3] world positions
    scales: Tensor  # [N, 3] log standard deviations
    quats: Tensor  # [N, 4] rotation, w first
    opacities: Tensor  # [N] logits
    sh0: Tensor  # [N, 1, 3]
    shN: Tensor  # [N, K-1, 3], K = (sh_degree+1)^2

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        expect = {
            "means": (n, 3),
            "scales": (n, 3),
            "quats": (n, 4),
            "opacities": (n,),
            "sh0": (n, 1, 3),
        }
        for name, shape in expect.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape:
                raise ValueError(f"GaussianModel.{name} has shape {tuple(t.shape)}, expected {shape}")
        if self.shN.ndim != 3 or self.shN.shape[0] != n or self.shN.shape[2] != 3:
            raise ValueError(f"GaussianModel.shN has shape {tuple(self.shN.shape)}, expected ({n}, K-1, 3)")
        sh_degree_from_bases(self.shN.shape[1] + 1)

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_bases(self.shN.shape[1] + 1)

    @property
    def device(self) -> torch.device:
        return self.means.device

    def tensors(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_params(self, requires_grad: bool = True) -> torch.nn.ParameterDict:
        """A gsplat-style ``ParameterDict`` holding copies of the fields."""
        return torch.nn.ParameterDict(
            {k: torch.nn.Parameter(v.detach().clone(memory_format=torch.contiguous_format), requires_grad=requires_grad) for k, v in self.tensors().items()}
        )

    @classmethod
    def from_params(cls, params: torch.nn.ParameterDict | dict[str, Tensor]) -> GaussianModel:
        return cls(**{k: params[k].detach().clone() for k in PARAM_NAMES})

    def to(self, device: torch.device | str) -> GaussianModel:
        return GaussianModel(**{k: v.to(device) for k, v in self.tensors().items()})

    def detach(self) -> GaussianModel:
        return GaussianModel(**{k: v.detach().clone() for k, v in self.tensors().items()})

    def nbytes(self) -> int:
        """Size of the parameters in bytes (what a transfer of this model costs)."""
        return int(sum(v.numel() * v.element_size() for v in self.tensors().values()))

    # --------------------------------------------------------------- activated
    def activated_scales(self) -> Tensor:  # [N, 3]
        return torch.exp(self.scales)

    def activated_opacities(self) -> Tensor:  # [N]
        return torch.sigmoid(self.opacities)

    def colors(self) -> Tensor:
        """SH coefficients [N, K, 3] as the rasterizer takes them."""
        return torch.cat([self.sh0, self.shN], dim=1)

    # -------------------------------------------------------------- constructors
    @classmethod
    def empty(cls, sh_degree: int = 3, device: torch.device | str = "cpu") -> GaussianModel:
        k = num_sh_bases(sh_degree) - 1
        z = torch.zeros
        return cls(z(0, 3, device=device), z(0, 3, device=device), z(0, 4, device=device),
                   z(0, device=device), z(0, 1, 3, device=device), z(0, k, 3, device=device))

    @classmethod
    def from_points(
        cls,
        points: np.ndarray | Tensor,  # [P, 3]
        colors: np.ndarray | Tensor,  # [P, 3] in [0, 1] (float) or 0..255 (uint8)
        sh_degree: int = 3,
        init_opacity: float = 0.1,
        init_scale: float = 1.0,
        device: torch.device | str = "cpu",
    ) -> GaussianModel:
        """Initialise as 3DGS does: isotropic scales from the mean distance to the 3 nearest neighbours,
        identity rotations, opacity ``init_opacity``, DC colour from the point colour, zero higher bands."""
        pts = torch.as_tensor(np.asarray(points, dtype=np.float32)).reshape(-1, 3)
        col_np = np.asarray(colors)
        col = torch.as_tensor(col_np.astype(np.float32) / 255.0 if col_np.dtype == np.uint8 else col_np.astype(np.float32))
        col = col.reshape(-1, 3)
        if len(pts) != len(col):
            raise ValueError(f"{len(pts)} points but {len(col)} colours")
        if not torch.isfinite(pts).all():
            raise ValueError("initial points contain non-finite coordinates")
        n = len(pts)
        if n == 0:
            return cls.empty(sh_degree, device)
        dist = knn_mean_distance(pts.numpy().astype(np.float64), k=3)
        log_scale = torch.log(torch.as_tensor(dist, dtype=torch.float32) * init_scale).unsqueeze(1).repeat(1, 3)
        quats = torch.zeros(n, 4)
        quats[:, 0] = 1.0
        opac = torch.full((n,), float(np.log(init_opacity / (1 - init_opacity))))
        sh0 = rgb_to_sh0(col).unsqueeze(1)
        shN = torch.zeros(n, num_sh_bases(sh_degree) - 1, 3)
        return cls(pts, log_scale, quats, opac, sh0, shN).to(device)

    # ------------------------------------------------------------- set algebra
    def select(self, mask_or_index: Tensor) -> GaussianModel:
        """The Gaussians picked by a bool mask [N] or an index tensor."""
        return GaussianModel(**{k: v[mask_or_index] for k, v in self.tensors().items()})

    def with_sh_degree(self, degree: int) -> GaussianModel:
        """Same Gaussians with SH truncated or zero-padded to ``degree``."""
        k = num_sh_bases(degree) - 1
        cur = self.shN.shape[1]
        shN = self.shN[:, :k] if k <= cur else torch.cat(
            [self.shN, self.shN.new_zeros(len(self), k - cur, 3)], dim=1)
        return GaussianModel(self.means, self.scales, self.quats, self.opacities, self.sh0, shN)

    @staticmethod
    def concatenate(models: Sequence[GaussianModel]) -> GaussianModel:
        """All Gaussians of ``models`` in one model (SH padded to the highest degree among them)."""
        if not models:
            raise ValueError("cannot concatenate an empty list of models")
        degree = max(m.sh_degree for m in models)
        ms = [m.with_sh_degree(degree) for m in models]
        return GaussianModel(**{k: torch.cat([getattr(m, k) for m in ms], dim=0) for k in PARAM_NAMES})

    def crop_to_polygon(self, polygon: Sequence[Sequence[float]] | np.ndarray, up: np.ndarray) -> GaussianModel:
        """Keep the Gaussians whose centre, projected on the ground plane of ``up``, lies inside
        ``polygon`` (a ground-plane ring [V, 2]); points on the boundary count as inside."""
        return self.select(torch.as_tensor(self.inside_polygon_mask(polygon, up)))

    def inside_polygon_mask(self, polygon: Sequence[Sequence[float]] | np.ndarray, up: np.ndarray) -> np.ndarray:
        import shapely

        from radiant.data.ground import to_ground

        ring = np.asarray(polygon, dtype=np.float64)
        if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
            raise ValueError(f"polygon must be a ring of at least 3 [x, y] vertices, got shape {ring.shape}")
        poly = shapely.Polygon(ring)
        xy = to_ground(self.means.detach().cpu().numpy(), up)
        return np.asarray(shapely.intersects_xy(poly, xy[:, 0], xy[:, 1]), dtype=bool)


def knn_mean_distance(points: np.ndarray, k: int = 3) -> np.ndarray:
    """Mean distance [P] from each point to its ``k`` nearest other points (floored at 1e-7)."""
    from scipy.spatial import cKDTree

    p = len(points)
    if p == 1:
        return np.array([1e-2])
    kk = min(k, p - 1)
    d, _ = cKDTree(points).query(points, k=kk + 1)
    return np.maximum(np.asarray(d)[:, 1:].mean(axis=1), 1e-7)
