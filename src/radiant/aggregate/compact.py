"""Compaction after retraining: remove the Gaussians no synthetic view needs (issue 17).

Where a Gaussian ``i`` is composited into pixel ``p`` it contributes the blending weight
``w_ip = α_ip T_ip``; removing it changes that pixel by ``w_ip (c_i − C_behind)``, at most
``w_ip`` per channel for colours in [0, 1]. So a Gaussian is removed only when

* its opacity is at most ``tolerance`` (every ``w_ip ≤ α_i``), or
* in every synthetic view, the sum of its blending weights over all pixels is at most
  ``tolerance`` (so is every single ``w_ip``),

and no pixel of any synthetic view changes by more than ``tolerance`` when any one removed
Gaussian is taken out (the stated tolerance; a test removes each one and looks). The summed
weights come from one backward pass per camera: render the model with every colour set to 1,
sum the image, and the gradient of that sum with respect to Gaussian ``i``'s colour is
``Σ_p w_ip``. Only cameras are needed, no target, so it runs on every part's cameras, not just
the retrained views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel


@dataclass(frozen=True)
class Compaction:
    model: GaussianModel
    transparent: int
    """Removed by the opacity rule."""
    unseen: int
    """Removed by the blending-weight rule (and not already by the opacity rule)."""
    tolerance: float


def blend_weight_sums(model: GaussianModel, cameras: Sequence[Camera], backend: str = "auto") -> torch.Tensor:
    """[N]: for each Gaussian, the largest over ``cameras`` of its blending weights summed over the
    view's pixels (see the module docstring)."""
    from radiant.render import rasterize

    n = len(model)
    best = torch.zeros(n)
    if n == 0:
        return best
    means, quats = model.means.detach(), model.quats.detach()
    scales, opac = model.activated_scales().detach(), model.activated_opacities().detach()
    ones = torch.ones(n, 3, requires_grad=True)
    for cam in cameras:
        viewmat = torch.as_tensor(cam.viewmat, dtype=torch.float32)[None]
        K = torch.as_tensor(cam.K, dtype=torch.float32)[None]
        render, _alpha, _info = rasterize(means, quats, scales, opac, ones, viewmat, K, cam.width, cam.height,
                                          backgrounds=torch.zeros(1, 3), backend=backend)  # type: ignore[arg-type]
        render[..., 0].sum().backward()
        assert ones.grad is not None
        best = torch.maximum(best, ones.grad[:, 0].detach())
        ones.grad = None
    return best


def compact(model: GaussianModel, cameras: Sequence[Camera], tolerance: float, backend: str = "auto") -> Compaction:
    """``model`` less the Gaussians whose removal changes no pixel of a view at ``cameras`` by more
    than ``tolerance`` (each alone; see the module docstring). ``tolerance`` 0 removes nothing."""
    if tolerance <= 0 or len(model) == 0:
        return Compaction(model, 0, 0, tolerance)
    transparent = model.activated_opacities().detach() <= tolerance
    unseen = blend_weight_sums(model, cameras, backend) <= tolerance
    drop = transparent | unseen
    return Compaction(model.select(~drop), int(transparent.sum()), int((unseen & ~transparent).sum()), tolerance)
