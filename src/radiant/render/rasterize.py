"""``rasterize``: render 3D Gaussians into C pinhole cameras (gsplat 1.5.3 "classic" semantics).

One entry point, three backends with the same maths:

* ``native`` — the C++/OpenMP tile rasterizer (``radiant.render.native``), CPU float32;
* ``torch``  — the dense pure-torch reference (``radiant.render.reference``), autograd;
* ``gsplat`` — ``gsplat.rendering.rasterization`` (CUDA tensors).

``auto`` picks ``gsplat`` for CUDA tensors and ``native`` otherwise.  The returned ``info``
follows gsplat's non-packed contract, so ``gsplat.strategy.DefaultStrategy`` works on it.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
from torch import Tensor

from radiant.render import native, native_library, reference
from radiant.render._sh import sh_to_color

Backend = Literal["auto", "native", "torch", "gsplat"]
RenderMode = Literal["RGB", "RGB+ED"]
TILE_SIZE = 16


def _check_inputs(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    sh_degree: int | None,
    backgrounds: Tensor | None,
    render_mode: str,
    n_rest_bands: int = 0,
) -> None:
    if means.dim() != 2 or means.shape[-1] != 3:
        raise ValueError(f"rasterize: means must be [N, 3], got {tuple(means.shape)}")
    N = means.shape[0]
    if quats.shape != (N, 4):
        raise ValueError(f"rasterize: quats must be [N, 4] = [{N}, 4], got {tuple(quats.shape)}")
    if scales.shape != (N, 3):
        raise ValueError(f"rasterize: scales must be [N, 3] = [{N}, 3], got {tuple(scales.shape)}")
    if opacities.shape != (N,):
        raise ValueError(f"rasterize: opacities must be [N] = [{N}], got {tuple(opacities.shape)}")
    if viewmats.dim() != 3 or viewmats.shape[1:] != (4, 4):
        raise ValueError(f"rasterize: viewmats must be [C, 4, 4], got {tuple(viewmats.shape)}")
    C = viewmats.shape[0]
    if Ks.shape != (C, 3, 3):
        raise ValueError(f"rasterize: Ks must be [C, 3, 3] = [{C}, 3, 3], got {tuple(Ks.shape)}")
    if width < 1 or height < 1:
        raise ValueError(f"rasterize: image size must be positive, got {width}x{height}")
    if sh_degree is None:
        if colors.dim() != 2 or colors.shape != (N, 3):
            raise ValueError(
                f"rasterize: without sh_degree colors must be [N, 3] = [{N}, 3], got {tuple(colors.shape)}"
            )
    else:
        if not 0 <= sh_degree <= 3:
            raise ValueError(f"rasterize: sh_degree must be 0..3, got {sh_degree}")
        K = (sh_degree + 1) ** 2
        if colors.dim() != 3 or colors.shape[0] != N or colors.shape[2] != 3 or colors.shape[1] + n_rest_bands < K:
            raise ValueError(
                f"rasterize: SH coefficients must be [N, K>={K}, 3] for degree {sh_degree}, "
                f"got {tuple(colors.shape)}"
            )
    if backgrounds is not None and backgrounds.shape != (C, 3):
        raise ValueError(f"rasterize: backgrounds must be [C, 3] = [{C}, 3], got {tuple(backgrounds.shape)}")
    if render_mode not in ("RGB", "RGB+ED"):
        raise ValueError(f"rasterize: render_mode must be 'RGB' or 'RGB+ED', got {render_mode!r}")


def resolve_backend(backend: str, device: torch.device) -> str:
    """The concrete backend ``auto`` stands for on ``device``."""
    if backend == "auto":
        return "gsplat" if device.type == "cuda" else "native"
    if backend not in ("native", "torch", "gsplat"):
        raise ValueError(f"rasterize: unknown backend {backend!r} (auto, native, torch or gsplat)")
    return backend


def rasterize(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4] (w, x, y, z), any norm
    scales: Tensor,  # [N, 3] activated
    opacities: Tensor,  # [N] activated
    colors: Tensor,  # [N, 3] or SH coefficients [N, K, 3]
    viewmats: Tensor,  # [C, 4, 4] world-to-camera, OpenCV
    Ks: Tensor,  # [C, 3, 3]
    width: int,
    height: int,
    sh_degree: int | None = None,
    backgrounds: Tensor | None = None,  # [C, 3]
    backend: Backend = "auto",
    render_mode: RenderMode = "RGB",
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    absgrad: bool = False,
    stats: dict[str, int] | None = None,
    sh_rest: Tensor | None = None,  # [N, K1, 3]
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Render Gaussians into C cameras -> (render [C,H,W,3|4], alpha [C,H,W,1], info).

    Equivalent to ``gsplat.rendering.rasterization(..., packed=False, rasterize_mode="classic")``.
    With ``render_mode="RGB+ED"`` the 4th channel is the expected depth
    ``sum_i w_i z_i / alpha``.  ``info`` holds ``means2d`` [C,N,2] (its ``.grad`` is the
    screen-space gradient after backward; ``.absgrad`` too with ``absgrad=True``), ``radii``
    [C,N,2] int32 (0 = culled), ``depths`` [C,N], ``conics`` [C,N,3], ``opacities`` [C,N],
    ``width``, ``height``, ``n_cameras``, ``tile_size`` and ``gaussian_ids=None``.
    ``stats`` (native only), when given, receives ``blends`` (pixel-Gaussian blends) and
    ``intersections`` (tile-Gaussian pairs).
    ``sh_rest`` (with ``sh_degree``): the SH bands after those in ``colors``; the same as passing
    ``torch.cat([colors, sh_rest], 1)``, but the native backend reads both without the copy (the
    trainer's ``sh0`` and ``shN`` parameters).
    """
    which = resolve_backend(backend, means.device)
    if sh_rest is not None:
        if sh_degree is None:
            raise ValueError("rasterize: sh_rest needs sh_degree (it holds higher SH bands)")
        if sh_rest.dim() != 3 or sh_rest.shape[0] != means.shape[0] or sh_rest.shape[2] != 3:
            raise ValueError(f"rasterize: sh_rest must be [N, K1, 3] with N = {means.shape[0]}, got {tuple(sh_rest.shape)}")
        if colors.dim() != 3:
            raise ValueError(f"rasterize: with sh_rest, colors must be SH bands [N, K0, 3], got {tuple(colors.shape)}")
        if which != "native":
            colors, sh_rest = torch.cat([colors, sh_rest], dim=1), None
    _check_inputs(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
        render_mode, n_rest_bands=0 if sh_rest is None else sh_rest.shape[1],
    )  # fmt: skip
    if which == "gsplat":
        return _rasterize_gsplat(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
            render_mode, near_plane, far_plane, radius_clip, eps2d, absgrad,
        )  # fmt: skip
    if means.device.type != "cpu":
        raise ValueError(f"rasterize: backend {which!r} needs CPU tensors, got {means.device}")
    if which == "native" and means.dtype != torch.float32:
        raise ValueError(f"rasterize: the native backend computes in float32, got {means.dtype}")
    if which == "torch" and absgrad:
        raise ValueError("rasterize: absgrad is only supported by the native and gsplat backends")
    impl: Any = native if which == "native" else reference
    C, N = viewmats.shape[0], means.shape[0]
    radii, means2d, depths, conics = impl.project(
        means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near_plane, far_plane,
        radius_clip,
    )  # fmt: skip
    if sh_degree is None:
        cols = colors[None].expand(C, N, colors.shape[-1])
    else:
        if which == "native":  # (the kernel takes the camera centres from viewmats)
            cols = native.sh_colors(sh_degree, means, colors, viewmats, rest=sh_rest, radii=radii)
        else:
            campos = torch.linalg.inv(viewmats.detach())[:, :3, 3]  # [C, 3] camera centres
            dirs = means[None, :, :] - campos[:, None, :]  # [C, N, 3]
            cols = sh_to_color(sh_degree, dirs, colors[None].expand(C, *colors.shape))
            cols = torch.clamp_min(cols + 0.5, 0.0)
    bgs = backgrounds
    if render_mode == "RGB+ED":
        cols = torch.cat([cols, depths[..., None]], dim=-1)
        if bgs is not None:
            bgs = torch.cat([bgs, torch.zeros_like(bgs[:, :1])], dim=-1)
    opac = opacities[None].expand(C, N)
    if which == "native":
        render, alpha = native.rasterize_pixels(
            means2d, conics, cols, opac, radii, depths, width, height, bgs, absgrad=absgrad, stats=stats
        )
    else:
        render, alpha = reference.rasterize_pixels(
            means2d, conics, cols, opac, radii, depths, width, height, bgs
        )
    if render_mode == "RGB+ED":
        render = torch.cat([render[..., :3], render[..., 3:] / alpha.clamp(min=1e-10)], dim=-1)
    info: dict[str, Any] = {
        "batch_ids": None,
        "camera_ids": None,
        "gaussian_ids": None,
        "radii": radii,
        "means2d": means2d,
        "depths": depths,
        "conics": conics,
        "opacities": opac,
        "width": width,
        "height": height,
        "tile_size": TILE_SIZE,
        "tile_width": math.ceil(width / TILE_SIZE),
        "tile_height": math.ceil(height / TILE_SIZE),
        "n_batches": 1,
        "n_cameras": C,
        "backend": which,
    }
    return render, alpha, info


def visible_rows(radii: Tensor) -> Tensor:
    """Ascending int32 rows of the Gaussians some camera of a rasterization saw (``info["radii"]``
    [C, N, 2] above zero): natively on the CPU, else ``nonzero((radii > 0).all(-1).any(0))`` (gsplat's
    test), on the tensors' device."""
    if radii.device.type == "cpu" and native_library.is_available():
        return native.visible_rows(radii)
    return torch.nonzero((radii > 0).all(dim=-1).any(dim=0)).squeeze(1).to(torch.int32)


def _rasterize_gsplat(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    sh_degree: int | None,
    backgrounds: Tensor | None,
    render_mode: str,
    near_plane: float,
    far_plane: float,
    radius_clip: float,
    eps2d: float,
    absgrad: bool,
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    if means.device.type != "cuda":
        raise ValueError(f"rasterize: the gsplat backend needs CUDA tensors, got {means.device}")
    from gsplat.rendering import rasterization

    render, alpha, info = rasterization(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height,
        near_plane=near_plane, far_plane=far_plane, radius_clip=radius_clip, eps2d=eps2d,
        sh_degree=sh_degree, packed=False, tile_size=TILE_SIZE, backgrounds=backgrounds,
        render_mode=render_mode, absgrad=absgrad, rasterize_mode="classic",
    )  # fmt: skip
    info["backend"] = "gsplat"
    return render, alpha, info
