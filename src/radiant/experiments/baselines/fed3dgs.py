"""Fed3DGS-style sequential fusion (Suzuki 2024, arXiv:2403.11460): the cloud's global update.

Fed3DGS has no edges: every client uploads its 3DGS model to the server, which folds the client
models into one global model one after another. This module is that update, on models and
cameras only (no image is read: every target is a rendering of a model). For each incoming
model ``L`` with its cameras ``C_L`` (what Fed3DGS's ``update_model``/``distillation`` do):

1. split the global model ``G`` into the Gaussians some camera of ``C_L`` sees in its frustum
   (``G_vis``, frustum bound 1.3 in normalised coordinates, as Fed3DGS) and the rest, which is
   kept untouched;
2. targets: ``L`` rendered at ``C_L``, and ``G_vis`` rendered at up to ``|C_L|`` of the cameras the
   global model was built from, sampled without replacement with weights = how many of ``L``'s
   Gaussians each camera sees (only cameras that see some);
3. cap the opacity of every Gaussian of ``L``, and of every Gaussian of ``G_vis`` within the
   median nearest-neighbour distance of ``L``'s Gaussians of one of them, at ``max_opacity``
   (0.05), so that overlapping copies start faint and distillation decides which to keep;
4. concatenate ``G_vis`` and ``L`` and distil for ``epochs`` passes over the targets with
   ``0.8 L1 + 0.2 D-SSIM``, optimising opacities and colours only (positions, scales and
   rotations frozen);
5. prune opacities below ``prune_opacity``; the new global model is the untouched rest plus the
   distilled part; ``C_L`` joins the global model's cameras.

The first model is the initial global model. What we kept and what we simplified (no appearance
MLP and hash grid, no entropy regulariser, order by arrival rather than by image overlap) is in
docs/decisions.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from radiant.aggregate.retrain import (
    AggregateConfig,
    AggregationPart,
    aggregate_models,
    render_synthetic_views,
)
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel


@dataclass(frozen=True)
class Fed3DGSConfig:
    """The update's settings (Fed3DGS's defaults where it has one)."""

    epochs: int = 10
    """Distillation passes over each update's targets (Fed3DGS: ``n_kd_epoch``; here the
    experiment's aggregation epochs, so both fusions get the same number of passes)."""
    max_opacity: float = 0.05
    """Opacity cap of the incoming Gaussians and of the global ones next to them (step 3)."""
    prune_opacity: float = 0.005
    """Gaussians below this opacity after distillation are removed (step 5)."""
    frustum_bound: float = 1.3
    """A point is in a camera's frustum when its normalised image coordinates are within this."""
    ssim_lambda: float = 0.2
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    backend: str = "auto"
    seed: int = 0
    num_threads: int | None = None

    def aggregation(self) -> AggregateConfig:
        # plain retraining of the concatenation (aggregate_models): Fed3DGS has none of issue 17's refinements
        return AggregateConfig.paper_defaults(epochs=self.epochs, optimise="appearance",
                                              prune_opacity=self.prune_opacity, ssim_lambda=self.ssim_lambda,
                                              background=self.background, backend=self.backend, seed=self.seed,
                                              num_threads=self.num_threads)


@dataclass(frozen=True)
class UpdateRecord:
    """What one sequential update did, and what it cost on this host."""

    part: str
    host_s: float
    cpu_s: float
    """Process CPU time of the update (all threads)."""
    render_s: float
    retrain_s: float
    local_views: int
    global_views: int
    visible: int
    """Global Gaussians inside the incoming cameras' frusta (the part the update rewrites)."""
    capped: int
    """Global Gaussians next to the incoming ones whose opacity was capped."""
    gaussians_in: int
    gaussians_out: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def frustum_counts(means: np.ndarray, cameras: Sequence[Camera], bound: float = 1.3) -> np.ndarray:
    """[C, N] bool: point n in camera c's frustum (in front of it, normalised coordinates within ``bound``)."""
    pts = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(cameras), len(pts)), dtype=bool)
    for i, cam in enumerate(cameras):
        p = pts @ cam.R.T + cam.t
        z = p[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = (cam.K[0, 0] * p[:, 0] / zs + cam.K[0, 2]) / cam.width * 2.0 - 1.0
        v = (cam.K[1, 1] * p[:, 1] / zs + cam.K[1, 2]) / cam.height * 2.0 - 1.0
        out[i] = front & (np.abs(u) <= bound) & (np.abs(v) <= bound)
    return out


def sample_cameras(local_means: np.ndarray, cameras: Sequence[Camera], max_cameras: int,
                   rng: np.random.Generator, bound: float = 1.3) -> list[Camera]:
    """Up to ``max_cameras`` of ``cameras`` that see some of ``local_means``, drawn without
    replacement with probability proportional to how many they see (Fed3DGS's ``sample_cameras``)."""
    if not cameras or max_cameras <= 0 or len(local_means) == 0:
        return []
    seen = frustum_counts(local_means, cameras, bound).sum(axis=1)
    candidates = np.flatnonzero(seen > 0)
    if len(candidates) <= max_cameras:
        return [cameras[int(i)] for i in candidates]
    w = seen[candidates].astype(np.float64)
    picked = rng.choice(len(candidates), size=max_cameras, replace=False, p=w / w.sum())
    return [cameras[int(candidates[i])] for i in sorted(picked)]


def near_mask(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """[len(points)] bool: within the median nearest-neighbour spacing of ``reference`` of one of its points."""
    from scipy.spatial import cKDTree

    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(ref) < 2 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    tree = cKDTree(ref)
    spacing, _ = tree.query(ref, k=2)
    eps = float(np.median(spacing[:, 1]))
    dist, _ = tree.query(pts, k=1, distance_upper_bound=eps)
    return np.isfinite(dist)


def cap_opacity(model: GaussianModel, mask: np.ndarray | None, max_opacity: float) -> GaussianModel:
    """``model`` with the opacity of the Gaussians in ``mask`` (all if None) capped at ``max_opacity``."""
    cap = float(np.log(max_opacity / (1.0 - max_opacity)))  # the logit of the cap
    logits = model.opacities.detach().clone()
    sel = torch.ones(len(model), dtype=torch.bool) if mask is None else torch.from_numpy(np.asarray(mask, bool))
    logits[sel] = torch.clamp(logits[sel], max=cap)
    t = model.tensors()
    t["opacities"] = logits
    return GaussianModel(**{k: v.detach() for k, v in t.items()})


class SequentialFusion:
    """The server's global model, updated by one incoming model at a time (module docstring)."""

    def __init__(self, config: Fed3DGSConfig | None = None) -> None:
        self.config = config or Fed3DGSConfig()
        self.model: GaussianModel | None = None
        self.cameras: list[Camera] = []
        self.records: list[UpdateRecord] = []
        self._rng = np.random.default_rng(self.config.seed)

    def add(self, part: AggregationPart) -> UpdateRecord:
        """Fold ``part`` (a device model and its cameras) into the global model."""
        t0, cpu0 = time.perf_counter(), time.process_time()
        if len(part.model) == 0:  # a device that produced nothing has nothing to add
            rec = UpdateRecord(part.name, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0,
                               0 if self.model is None else len(self.model),
                               0 if self.model is None else len(self.model))
        elif self.model is None:
            self.model = part.model.detach()
            rec = UpdateRecord(part.name, time.perf_counter() - t0, time.process_time() - cpu0, 0.0, 0.0,
                               len(part.cameras), 0, 0, 0, len(part.model), len(part.model))
        else:
            rec = self._update(part, t0, cpu0)
        self.cameras.extend(part.cameras)
        self.records.append(rec)
        return rec

    def _update(self, part: AggregationPart, t0: float, cpu0: float) -> UpdateRecord:
        cfg = self.config
        assert self.model is not None
        g = self.model
        g_means = g.means.detach().cpu().numpy()
        l_means = part.model.means.detach().cpu().numpy()
        vis = frustum_counts(g_means, part.cameras, cfg.frustum_bound).any(axis=0)
        vis_t = torch.from_numpy(vis)
        g_vis, g_rest = g.select(vis_t), g.select(~vis_t)
        sampled = sample_cameras(l_means, self.cameras, len(part.cameras), self._rng, cfg.frustum_bound)
        # targets from the models as they arrived, before any opacity is capped
        teachers = [AggregationPart(part.name, part.model, tuple(part.cameras))]
        if len(g_vis) and sampled:
            teachers.append(AggregationPart("global", g_vis, tuple(sampled)))
        views = render_synthetic_views(teachers, cfg.background, cfg.backend)
        near = near_mask(g_vis.means.detach().cpu().numpy(), l_means)
        students = [AggregationPart("global", cap_opacity(g_vis, near, cfg.max_opacity), tuple(sampled)),
                    AggregationPart(part.name, cap_opacity(part.model, None, cfg.max_opacity), tuple(part.cameras))]
        fused = aggregate_models(students, cfg.aggregation(), views=views)
        pieces = [m for m in (g_rest, fused.model) if len(m)]
        self.model = GaussianModel.concatenate(pieces) if pieces else GaussianModel.empty(g.sh_degree)
        return UpdateRecord(part.name, time.perf_counter() - t0, time.process_time() - cpu0, views.seconds,
                            fused.retrain_s, len(part.cameras), len(sampled), int(vis.sum()), int(near.sum()),
                            len(g) + len(part.model), len(self.model))
