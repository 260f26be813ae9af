"""The torch reference: float64 gradcheck, and agreement with gsplat's own torch projection."""

from __future__ import annotations

import torch
from gsplat.cuda._torch_impl import _fully_fused_projection, _quat_scale_to_covar_preci
from render_scenes import random_scene

from radiant.render import rasterize
from radiant.render._sh import sh_to_color
from radiant.render.reference import project


def tiny_scene(sh_degree: int | None) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    dtype = torch.float64
    means = torch.tensor([[0.1, -0.05, 3.0], [-0.2, 0.1, 3.5], [0.05, 0.15, 4.0]], dtype=dtype)
    quats = torch.randn(3, 4, dtype=dtype)
    scales = torch.tensor([[0.3, 0.2, 0.25], [0.2, 0.4, 0.3], [0.35, 0.3, 0.2]], dtype=dtype)
    opacities = torch.tensor([0.6, 0.7, 0.8], dtype=dtype)
    if sh_degree is None:
        colors = torch.rand(3, 3, dtype=dtype)
    else:
        colors = torch.randn(3, (sh_degree + 1) ** 2, 3, dtype=dtype) * 0.3
    vm = torch.eye(4, dtype=dtype)[None]
    vm[0, :3, 3] = torch.tensor([0.02, -0.03, 0.1], dtype=dtype)
    K = torch.tensor([[8.0, 0, 4.1], [0, 8.5, 2.9], [0, 0, 1]], dtype=dtype)[None]
    return [means, quats, scales, opacities, colors], vm, K


def test_gradcheck_reference_rgb() -> None:
    params, vm, K = tiny_scene(None)
    bg = torch.tensor([[0.2, 0.1, 0.4]], dtype=torch.float64)

    def f(*p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, a, _ = rasterize(*p, vm, K, 8, 6, backgrounds=bg, backend="torch")
        return r, a

    inputs = tuple(p.clone().requires_grad_(True) for p in params)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gradcheck_reference_sh_and_depth() -> None:
    params, vm, K = tiny_scene(2)

    def f(*p: torch.Tensor) -> torch.Tensor:
        r, _, _ = rasterize(*p, vm, K, 8, 6, sh_degree=2, render_mode="RGB+ED", backend="torch")
        return r

    inputs = tuple(p.clone().requires_grad_(True) for p in params)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_projection_matches_gsplat_torch_impl() -> None:
    scene = random_scene(5, n=300)
    radii, means2d, depths, conics = project(
        scene.means, scene.quats, scene.scales, torch.ones_like(scene.opacities), scene.viewmats, scene.Ks,
        scene.width, scene.height, 0.3, 0.01, 1e10, 0.0,
    )  # fmt: skip
    covars, _ = _quat_scale_to_covar_preci(scene.quats, scene.scales, compute_preci=False, triu=False)
    g_radii, g_means2d, g_depths, g_conics, _ = _fully_fused_projection(
        scene.means, covars, scene.viewmats, scene.Ks, scene.width, scene.height
    )
    vis = (radii > 0).all(-1)
    assert vis.sum() > 50
    assert ((g_radii > 0).all(-1) | ~vis).all()  # everything we keep, gsplat keeps
    torch.testing.assert_close(means2d[vis], g_means2d[vis], rtol=1e-5, atol=1e-3)
    torch.testing.assert_close(conics[vis], g_conics[vis], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(depths, g_depths)
    # opacity 1: extend = sqrt(2 ln 255) = 3.329 vs gsplat-torch's 3.33, radii within one pixel
    assert (g_radii[vis] - radii[vis]).abs().max() <= 1


def test_sh_matches_gsplat_torch_impl() -> None:
    from gsplat.cuda._torch_impl import _spherical_harmonics

    torch.manual_seed(3)
    dirs = torch.randn(50, 3)
    coeffs = torch.randn(50, 16, 3)
    for degree in range(4):
        torch.testing.assert_close(
            sh_to_color(degree, dirs, coeffs), _spherical_harmonics(degree, dirs, coeffs)
        )


def test_opacity_bound_radius_culls_faint() -> None:
    """Gaussians a camera sees at their opacity are culled by both projections once it is below 1/255,
    and most stay just above it (the cut is the opacity's, not the position's)."""
    from radiant.render import native, reference

    scene = random_scene(6, n=200)

    def radii_at(module, opacities: torch.Tensor) -> torch.Tensor:
        return module.project(
            scene.means, scene.quats, scene.scales, opacities, scene.viewmats, scene.Ks, scene.width, scene.height,
            0.3, 0.01, 1e10, 0.0,
        )[0]  # fmt: skip

    seen = (radii_at(native, scene.opacities) > 0).all(-1).any(0)
    assert int(seen.sum()) > 50
    for module in (native, reference):
        faint = scene.opacities.clone()
        faint[seen] = 0.9 / 255.0
        assert (radii_at(module, faint)[:, seen] == 0).all(), module.__name__
        above = scene.opacities.clone()
        above[seen] = 1.1 / 255.0
        assert float((radii_at(module, above) > 0).all(-1).any(0)[seen].float().mean()) > 0.5, module.__name__
