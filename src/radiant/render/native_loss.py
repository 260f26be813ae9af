"""The native image comparisons of the training loss: the separable blur of the SSIM window and
the fused L1 + SSIM, bound to torch autograd (the library: :mod:`radiant.render.native_library`).

Each is documented by the torch composition it is equivalent to; ``tests/render/test_render_ssim.py``
checks them against it.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from radiant.render.native_library import as_f32, library, ptr


class _SeparableBlur(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: Tensor, taps: Tensor) -> Tensor:  # type: ignore[override]
        ctx.taps = as_f32(taps)
        return _blur(as_f32(x), ctx.taps)

    @staticmethod
    def backward(ctx: Any, v_out: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        return _blur(as_f32(v_out), ctx.taps), None  # symmetric taps: the blur is self-adjoint


def _blur(x: Tensor, taps: Tensor) -> Tensor:
    out = torch.empty_like(x)
    H, W = x.shape[-2], x.shape[-1]
    planes = x.numel() // max(H * W, 1)
    library().rd_blur_sep(planes, H, W, (taps.numel() - 1) // 2, ptr(taps), ptr(x), ptr(out))
    return out


def separable_blur(x: Tensor, taps: Tensor) -> Tensor:
    """Blur every [H, W] plane of ``x`` [..., H, W] with ``taps`` [2R+1] (symmetric) along x then y.

    Equivalent to ``conv2d`` with the kernel ``outer(taps, taps)``, zero padding R, one
    plane at a time (the SSIM window), differentiable; float32 CPU.  Much faster than
    torch's grouped CPU convolution for this shape, forward and backward.
    """
    if taps.dim() != 1 or taps.numel() % 2 != 1 or not torch.equal(taps, taps.flip(0)):
        raise ValueError("separable_blur: taps must be a 1-D symmetric odd-length tensor")
    out = _SeparableBlur.apply(x, taps)
    return out  # type: ignore[no-any-return]


class _FusedL1SSIM(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, x: Tensor, y: Tensor, taps: Tensor, c1: float, c2: float, crop: int
    ) -> tuple[Tensor, Tensor]:
        xs, ys, tp = as_f32(x), as_f32(y), as_f32(taps)
        B, (H, W, C) = xs.numel() // max(xs.shape[-3:].numel(), 1), xs.shape[-3:]
        l1 = torch.empty(B, dtype=torch.float32)
        ssim = torch.empty(B, dtype=torch.float32)
        # dssim/dx, formed with the values. The kernel writes the rows whose window reaches a kept row:
        # with a crop of more than three radii the top rows' gradient (0) is not written, so zeroed here
        deep_crop = crop > 3 * ((tp.numel() - 1) // 2)
        grad = (torch.zeros_like(xs) if deep_crop else torch.empty_like(xs)) if x.requires_grad else None
        rc = library().rd_l1_ssim_fwd(
            B, H, W, C, (tp.numel() - 1) // 2, ptr(tp), ptr(xs), ptr(ys), c1, c2, crop, ptr(l1), ptr(ssim),
            ptr(grad),
        )  # fmt: skip
        if rc != 0:
            raise ValueError("fused SSIM: taps must be a 1-D symmetric odd-length tensor (of at most 31)")
        ctx.consts = (B, H, W, C)
        if grad is not None:
            ctx.save_for_backward(xs, ys, grad)
        lead = x.shape[:-3]
        return l1.reshape(lead), ssim.reshape(lead)

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: Any, v_l1: Tensor | None, v_ssim: Tensor | None
    ) -> tuple[Tensor | None, ...]:
        xs, ys, grad = ctx.saved_tensors
        B, H, W, C = ctx.consts
        v_x = torch.empty_like(xs)
        vl = None if v_l1 is None else as_f32(v_l1)  # held: a temporary's buffer would be freed before the call
        vs = None if v_ssim is None else as_f32(v_ssim)
        library().rd_l1_ssim_bwd(B, H, W, C, ptr(xs), ptr(ys), ptr(grad), ptr(vl), ptr(vs), ptr(v_x))
        return v_x, None, None, None, None, None


def _check_ssim_args(name: str, x: Tensor, y: Tensor, taps: Tensor, crop: int) -> None:
    if x.shape != y.shape or x.dim() < 3:
        raise ValueError(
            f"{name}: x and y must be equal [..., H, W, C] shapes, got {tuple(x.shape)}, {tuple(y.shape)}"
        )
    if y.requires_grad:
        raise ValueError(f"{name}: the reference image y must not require a gradient")
    # (symmetry is checked by the kernel: a tensor comparison here would cost more than the check)
    if taps.dim() != 1 or taps.numel() % 2 != 1:
        raise ValueError(f"{name}: taps must be a 1-D symmetric odd-length tensor")
    if taps.numel() > 31:
        raise ValueError(f"{name}: at most 31 taps, got {taps.numel()}")
    H, W = x.shape[-3], x.shape[-2]
    if not 0 <= 2 * crop < min(H, W):
        raise ValueError(f"{name}: crop {crop} leaves no pixel of a {H}x{W} image")


def fused_ssim(x: Tensor, y: Tensor, taps: Tensor, c1: float, c2: float, crop: int) -> Tensor:
    """Mean SSIM of channel-last images x, y [..., H, W, C] -> [...], one fused native pass.

    Equivalent to blurring ``x, y, x*x, y*y, x*y`` per channel with ``outer(taps, taps)``
    (zero padding R = len(taps) // 2), forming the SSIM map
    ``(2 mu_x mu_y + c1)(2 s_xy + c2) / ((mu_x^2 + mu_y^2 + c1)(s_xx + s_yy + c2))`` and
    averaging it over the pixels at least ``crop`` from the border (``crop = 0``: the
    zero-padded SSIM of 3DGS; ``crop = R``: the 'valid' SSIM of scikit-image) and the
    channels.  Float32 CPU; differentiable with respect to ``x`` only (``y`` is the
    reference image and must not require a gradient).
    """
    _check_ssim_args("fused_ssim", x, y, taps, crop)
    out = _FusedL1SSIM.apply(x, y, taps, float(c1), float(c2), int(crop))
    return out[1]  # type: ignore[no-any-return]


def fused_l1_ssim(
    x: Tensor, y: Tensor, taps: Tensor, c1: float, c2: float, crop: int
) -> tuple[Tensor, Tensor]:
    """``(mean |x - y|, fused_ssim(x, y, ...))`` per image [...], both from one native pass.

    With ``x.requires_grad`` the pass also forms dSSIM/dx (SSIM is one number per image), so the
    backward of either output only scales a saved image: the loss of a training step
    (``(1 - lambda) L1 + lambda (1 - SSIM)``) costs one streaming pass forward and one backward.
    """
    _check_ssim_args("fused_l1_ssim", x, y, taps, crop)
    out = _FusedL1SSIM.apply(x, y, taps, float(c1), float(c2), int(crop))
    return out  # type: ignore[no-any-return]
