"""Binding of the native C++ rasterizer's ops to torch autograd (the library:
:mod:`radiant.render.native_library`).

Two private autograd functions mirror gsplat's split, so the gradient reaches ``means2d`` (and
``info["means2d"].grad``):

* ``_Project``: means, quats, scales (+ opacities, viewmats, Ks) -> radii, means2d,
  depths, conics; hand-written backward to means, quats and scales.
* ``_RasterizeToPixels``: means2d, conics, colours, opacities, backgrounds -> render,
  alpha; hand-written backward walking each pixel's list in reverse from the saved
  final transmittance.

and ``_SphericalHarmonics`` evaluates the view-dependent colours. Their torch equivalents are
:mod:`radiant.render.reference`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from radiant.render.native_library import as_f32, as_i32, library, loaded, ptr


class _Context:
    """Owns the C++ forward state (tile lists, last indices, final T) until garbage-collected."""

    def __init__(self, handle: int) -> None:
        self.handle = handle

    def __del__(self) -> None:
        if self.handle and (lib := loaded()) is not None:
            lib.rd_ctx_free(self.handle)
            self.handle = 0

    @property
    def n_blends(self) -> int:
        return int(library().rd_ctx_n_blends(self.handle))

    @property
    def n_isect(self) -> int:
        return int(library().rd_ctx_n_isect(self.handle))


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        means: Tensor,  # [N, 3]
        quats: Tensor,  # [N, 4]
        scales: Tensor,  # [N, 3]
        opacities: Tensor,  # [N]
        viewmats: Tensor,  # [C, 4, 4]
        Ks: Tensor,  # [C, 3, 3]
        width: int,
        height: int,
        eps2d: float,
        near_plane: float,
        far_plane: float,
        radius_clip: float,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        lib = library()
        C, N = viewmats.shape[0], means.shape[0]
        m, q, s, o = as_f32(means), as_f32(quats), as_f32(scales), as_f32(opacities)
        vm, K = as_f32(viewmats), as_f32(Ks)
        radii = torch.empty((C, N, 2), dtype=torch.int32)
        means2d = torch.empty((C, N, 2), dtype=torch.float32)
        depths = torch.empty((C, N), dtype=torch.float32)
        conics = torch.empty((C, N, 3), dtype=torch.float32)
        lib.rd_project_fwd(
            C, N, ptr(m), ptr(q), ptr(s), ptr(o), ptr(vm), ptr(K), width, height,
            eps2d, near_plane, far_plane, radius_clip,
            ptr(radii), ptr(means2d), ptr(depths), ptr(conics),
        )  # fmt: skip
        ctx.save_for_backward(m, q, s, vm, K, radii)
        ctx.width, ctx.height, ctx.eps2d = width, height, eps2d
        ctx.mark_non_differentiable(radii)
        ctx.set_materialize_grads(False)  # depths get no gradient unless they are rendered (RGB+ED)
        return radii, means2d, depths, conics

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: Any, v_radii: Tensor | None, v_means2d: Tensor, v_depths: Tensor, v_conics: Tensor
    ) -> tuple[Tensor | None, ...]:
        m, q, s, vm, K, radii = ctx.saved_tensors
        C, N = radii.shape[0], radii.shape[1]
        vmd = torch.zeros((C, N, 2), dtype=torch.float32) if v_means2d is None else as_f32(v_means2d)
        vd = None if v_depths is None else as_f32(v_depths)
        vc = torch.zeros((C, N, 3), dtype=torch.float32) if v_conics is None else as_f32(v_conics)
        v_means = torch.empty((N, 3), dtype=torch.float32)
        v_quats = torch.empty((N, 4), dtype=torch.float32)
        v_scales = torch.empty((N, 3), dtype=torch.float32)
        library().rd_project_bwd(
            C, N, ptr(m), ptr(q), ptr(s), ptr(vm), ptr(K), ctx.width, ctx.height, ctx.eps2d,
            ptr(radii), ptr(vmd), ptr(vd), ptr(vc), ptr(v_means), ptr(v_quats), ptr(v_scales),
        )  # fmt: skip
        return v_means, v_quats, v_scales, None, None, None, None, None, None, None, None, None


class _RasterizeToPixels(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        means2d: Tensor,  # [C, N, 2]
        conics: Tensor,  # [C, N, 3]
        colors: Tensor,  # [C, N, D]
        opacities: Tensor,  # [C, N]
        backgrounds: Tensor | None,  # [C, D]
        radii: Tensor,  # [C, N, 2] int32
        depths: Tensor,  # [C, N]
        width: int,
        height: int,
        absgrad: bool,
        stats: dict[str, int] | None,
    ) -> tuple[Tensor, Tensor]:
        lib = library()
        C, N, D = colors.shape
        m2, cn, col, op = as_f32(means2d), as_f32(conics), as_f32(colors), as_f32(opacities)
        bg = None if backgrounds is None else as_f32(backgrounds)
        rd = as_i32(radii)
        dep = as_f32(depths)
        render = torch.empty((C, height, width, D), dtype=torch.float32)
        alpha = torch.empty((C, height, width, 1), dtype=torch.float32)
        handle = lib.rd_raster_fwd(
            C, N, D, width, height, ptr(m2), ptr(cn), ptr(col), ptr(op), ptr(rd), ptr(dep),
            ptr(bg), ptr(render), ptr(alpha),
        )  # fmt: skip
        if not handle:
            raise MemoryError("native rasterizer forward failed (out of memory?)")
        state = _Context(handle)
        if stats is not None:
            stats["blends"] = stats.get("blends", 0) + state.n_blends
            stats["intersections"] = stats.get("intersections", 0) + state.n_isect
        ctx.state = state
        ctx.absgrad = absgrad
        ctx.means2d_ref = means2d  # absgrad is attached to the caller's tensor, as gsplat does
        ctx.has_bg = backgrounds is not None
        ctx.shape = (C, N, D)
        ctx.set_materialize_grads(False)  # an unused output (alpha, mostly) costs no zero image
        ctx.save_for_backward(alpha, *([bg] if bg is not None else []))  # the kernel keeps the rest
        return render, alpha

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: Any, v_render: Tensor | None, v_alpha: Tensor | None
    ) -> tuple[Tensor | None, ...]:
        alpha, *rest = ctx.saved_tensors
        bg = rest[0] if ctx.has_bg else None
        C, N, D = ctx.shape
        vr = (
            torch.zeros((C, *alpha.shape[1:3], D), dtype=torch.float32)
            if v_render is None
            else as_f32(v_render)
        )
        va = None if v_alpha is None else as_f32(v_alpha)
        v_means2d = torch.empty((C, N, 2), dtype=torch.float32)
        v_abs = torch.empty((C, N, 2), dtype=torch.float32) if ctx.absgrad else None
        v_conics = torch.empty((C, N, 3), dtype=torch.float32)
        v_colors = torch.empty((C, N, D), dtype=torch.float32)
        v_opac = torch.empty((C, N), dtype=torch.float32)
        rc = library().rd_raster_bwd(
            ctx.state.handle, ptr(bg), ptr(vr), ptr(va), ptr(v_means2d), ptr(v_abs), ptr(v_conics),
            ptr(v_colors), ptr(v_opac),
        )  # fmt: skip
        if rc != 0:
            raise MemoryError("native rasterizer backward failed (out of memory?)")
        if ctx.absgrad:
            ctx.means2d_ref.absgrad = v_abs
        v_bg = None
        if ctx.has_bg and ctx.needs_input_grad[4]:
            v_bg = ((1.0 - alpha) * vr).sum(dim=(1, 2))  # d render / d bg = final T
        return v_means2d, v_conics, v_colors, v_opac, v_bg, None, None, None, None, None, None


class _SphericalHarmonics(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        degree: int,
        means: Tensor,  # [N, 3]
        coeffs: Tensor,  # [N, K0, 3] (bands 0..K0-1)
        rest: Tensor | None,  # [N, K1, 3] (bands K0..K0+K1-1) or None
        viewmats: Tensor,  # [C, 4, 4]: the kernel takes the camera centres from them
        radii: Tensor | None,  # [C, N, 2] int32 (0 = culled: colour 0, no gradient) or None
    ) -> Tensor:
        lib = library()
        N, K0 = coeffs.shape[0], coeffs.shape[1]
        K1 = 0 if rest is None else rest.shape[1]
        C = viewmats.shape[0]
        m, cf, cp = as_f32(means), as_f32(coeffs), as_f32(viewmats)
        rs = None if rest is None else as_f32(rest)
        rd = None if radii is None else as_i32(radii)
        colors = torch.empty((C, N, 3), dtype=torch.float32)
        lib.rd_sh_fwd(C, N, K0, K1, degree, ptr(m), ptr(cp), ptr(cf), ptr(rs), ptr(rd), ptr(colors))
        ctx.degree = degree
        ctx.save_for_backward(m, cf, cp, rs, rd)  # rs, rd may be None
        return colors

    @staticmethod
    def backward(ctx: Any, v_colors: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        m, cf, cp, rs, rd = ctx.saved_tensors
        N, K0 = cf.shape[0], cf.shape[1]
        K1 = 0 if rs is None else rs.shape[1]
        C = cp.shape[0]
        v_coeffs = torch.empty_like(cf)
        v_rest = None if rs is None else torch.empty_like(rs)
        v_means = torch.empty_like(m)
        vc = as_f32(v_colors)  # held: a temporary's buffer would be freed before the call
        library().rd_sh_bwd(
            C, N, K0, K1, ctx.degree, ptr(m), ptr(cp), ptr(cf), ptr(rs), ptr(rd), ptr(vc),
            ptr(v_coeffs), ptr(v_rest), ptr(v_means),
        )  # fmt: skip
        return None, v_means, v_coeffs, v_rest, None, None


def visible_rows(radii: Tensor) -> Tensor:
    """The Gaussians seen by at least one camera of ``radii`` [C, N, 2] int32, as ascending int32
    rows: ``torch.nonzero((radii > 0).all(-1).any(0)).squeeze(1).int()`` (gsplat's test) in one pass."""
    rd = as_i32(radii)
    C, N = rd.shape[0], rd.shape[1]
    rows = torch.empty(N, dtype=torch.int32)
    n = library().rd_visible_rows(C, N, ptr(rd), ptr(rows))
    return rows[:n]


def sh_colors(
    degree: int,
    means: Tensor,  # [N, 3]
    coeffs: Tensor,  # [N, K0, 3]
    viewmats: Tensor,  # [C, 4, 4] world-to-camera
    rest: Tensor | None = None,  # [N, K1, 3]
    radii: Tensor | None = None,  # [C, N, 2]
) -> Tensor:  # [C, N, 3]
    """``clamp_min(SH_degree(normalise(means - campos)) . cat([coeffs, rest], 1) + 0.5, 0)`` (native),
    ``campos = inverse(viewmats)[:, :3, 3]`` the camera centres (computed in the kernel).

    ``rest`` holds the bands after ``coeffs`` (the trainer's ``shN`` after ``sh0``) and saves the
    concatenation. With ``radii`` only Gaussians visible in a camera are evaluated; the others get
    colour 0 and no gradient (exact for the compositor, which never reads culled Gaussians).
    """
    # (rasterize checks these before it calls here; the kernel reads (degree + 1)^2 bands from
    # coeffs, then rest: fewer is a read past the buffers)
    if not 0 <= degree <= 3:
        raise ValueError(f"sh_colors: degree must be 0..3, got {degree}")
    bands = coeffs.shape[1] + (0 if rest is None else rest.shape[1])
    if coeffs.dim() != 3 or bands < (degree + 1) ** 2:
        raise ValueError(f"sh_colors: degree {degree} needs {(degree + 1) ** 2} SH coefficients per Gaussian, "
                         f"got {bands} ({tuple(coeffs.shape)}{'' if rest is None else f' + {tuple(rest.shape)}'})")
    out = _SphericalHarmonics.apply(degree, means, coeffs, rest, viewmats.detach(), radii)
    return out  # type: ignore[no-any-return]


def project(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    eps2d: float,
    near_plane: float,
    far_plane: float,
    radius_clip: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Native EWA projection (same maths as ``reference.project``)."""
    out = _Project.apply(
        means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near_plane, far_plane,
        radius_clip,
    )  # fmt: skip
    return out  # type: ignore[no-any-return]


def rasterize_pixels(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    radii: Tensor,
    depths: Tensor,
    width: int,
    height: int,
    backgrounds: Tensor | None,
    absgrad: bool = False,
    stats: dict[str, int] | None = None,
) -> tuple[Tensor, Tensor]:
    """Native tile compositing (same maths as ``reference.rasterize_pixels``)."""
    if colors.shape[-1] not in (1, 3, 4):
        raise ValueError(f"native rasterizer supports 1, 3 or 4 channels, got {colors.shape[-1]}")
    out = _RasterizeToPixels.apply(
        means2d, conics, colors, opacities, backgrounds, radii, depths, width, height, absgrad, stats
    )
    return out  # type: ignore[no-any-return]
