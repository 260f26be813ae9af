"""The training loss of Eqn. 4: ``(1 - λ)·L1 + λ·(1 - SSIM)``.

SSIM is the standard 11×11 Gaussian-window SSIM of :func:`radiant.metrics.ssim`. On float32
CPU images the rasterizer's fused native kernel computes the L1 and the same SSIM in one
streaming pass (blurs, SSIM map and the valid-region mean, with the SSIM gradient formed in the
same pass), so the loss's backward only scales a saved image; the pure-torch metric stays the
reference and serves CUDA, float64 and gradients to ``y``.
"""

from __future__ import annotations

import torch

from radiant.metrics import ssim
from radiant.metrics.image import SSIM_K1, SSIM_K2, SSIM_RADIUS, SSIM_WIN_SIZE, gaussian_window_1d
from radiant.render import native_library, native_loss

_WINDOW: torch.Tensor | None = None  # the float32 SSIM taps, made once (the loss runs every step)


def _window() -> torch.Tensor:
    global _WINDOW
    if _WINDOW is None:
        _WINDOW = gaussian_window_1d()
    return _WINDOW


def _native_applies(x: torch.Tensor, y: torch.Tensor) -> bool:
    if not (x.dtype == y.dtype == torch.float32 and x.device.type == y.device.type == "cpu"):
        return False
    if y.requires_grad or x.shape[-3] < SSIM_WIN_SIZE or x.shape[-2] < SSIM_WIN_SIZE:
        return False
    return native_library.is_available()


def _l1_ssim_native(x: torch.Tensor, y: torch.Tensor, data_range: float) -> tuple[torch.Tensor, torch.Tensor]:
    c1 = (SSIM_K1 * data_range) ** 2
    c2 = (SSIM_K2 * data_range) ** 2
    return native_loss.fused_l1_ssim(x, y, _window(), c1, c2, crop=SSIM_RADIUS)


def fast_ssim(x: torch.Tensor, y: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Mean SSIM per image [..., H, W, C] -> [...], equal to :func:`radiant.metrics.ssim` (to ~1e-6)."""
    if _native_applies(x, y):
        return _l1_ssim_native(x, y, data_range)[1]
    return ssim(x, y, data_range)


def photometric_loss(
    pred: torch.Tensor, gt: torch.Tensor, ssim_lambda: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eqn. 4 on [..., H, W, 3] images: returns (loss, l1, ssim)."""
    if _native_applies(pred, gt):
        l1_img, ssim_img = _l1_ssim_native(pred, gt, 1.0)
        # one image (the trainer's case): already scalars, no extra autograd nodes
        l1 = l1_img if l1_img.dim() == 0 else l1_img.mean()
        ssim_val = ssim_img if ssim_img.dim() == 0 else ssim_img.mean()
    else:
        l1 = (pred - gt).abs().mean()
        ssim_val = ssim(pred, gt).mean()
    # = (1 - lambda) l1 + lambda (1 - ssim), with tensor-first operators (float - tensor is a Python-level op)
    return (1.0 - ssim_lambda) * l1 - ssim_lambda * ssim_val + ssim_lambda, l1, ssim_val
