"""Native kernel vs the torch reference: forward values and gradients."""

from __future__ import annotations

import pytest
import torch
from render_scenes import Scene, cameras, pile_scene, random_scene

from radiant.render import rasterize

FWD_TOL = 1e-4
GRAD_REL_TOL = 1e-3
NAMES = ["means", "quats", "scales", "opacities", "colors"]


def run(scene: Scene, backend: str, seed: int = 7, **kw: object) -> dict[str, object]:
    params = [p.clone().requires_grad_(True) for p in scene.params()]
    render, alpha, info = rasterize(
        *params, scene.viewmats, scene.Ks, scene.width, scene.height, sh_degree=scene.sh_degree,
        backend=backend, **kw,  # type: ignore[arg-type]
    )  # fmt: skip
    info["means2d"].retain_grad()
    g = torch.Generator().manual_seed(seed)
    w_render = torch.randn(render.shape, generator=g)
    w_alpha = torch.randn(alpha.shape, generator=g)
    ((render * w_render).sum() + (alpha * w_alpha).sum()).backward()
    grads = {n: p.grad for n, p in zip(NAMES, params, strict=True)}
    grads["means2d"] = info["means2d"].grad
    return {"render": render.detach(), "alpha": alpha.detach(), "info": info, "grads": grads}


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    scale = b.abs().max().item()
    return (a - b).abs().max().item() / max(scale, 1e-12)


def check_parity(scene: Scene, **kw: object) -> tuple[dict[str, object], dict[str, object]]:
    ref = run(scene, "torch", **kw)
    nat = run(scene, "native", **kw)
    assert torch.equal(ref["info"]["radii"], nat["info"]["radii"])  # type: ignore[index]
    assert (nat["render"] - ref["render"]).abs().max().item() <= FWD_TOL  # type: ignore[operator]
    assert (nat["alpha"] - ref["alpha"]).abs().max().item() <= FWD_TOL  # type: ignore[operator]
    for name, g_ref in ref["grads"].items():  # type: ignore[attr-defined]
        g_nat = nat["grads"][name]  # type: ignore[index]
        assert g_ref is not None and g_nat is not None, name
        assert g_ref.abs().max() > 0, f"{name}: reference gradient is all zero"
        assert rel_err(g_nat, g_ref) <= GRAD_REL_TOL, (name, rel_err(g_nat, g_ref))
    return ref, nat


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_scene_parity(seed: int) -> None:
    scene = random_scene(seed)
    ref, _ = check_parity(scene)
    radii = ref["info"]["radii"]  # type: ignore[index]
    # the scene really contains culled and visible Gaussians in each camera
    assert (radii[0] == 0).all(dim=-1).sum() > scene.means.shape[0] // 4
    assert (radii > 0).any(dim=-1).sum() > 50


def test_culled_behind_camera_and_near_plane() -> None:
    scene = random_scene(3)
    n = scene.means.shape[0]
    _, nat = check_parity(scene)
    radii = nat["info"]["radii"]  # type: ignore[index]
    k = n // 8
    assert (radii[0, : 2 * k] == 0).all()  # behind camera 0 / inside its near plane
    # a Gaussian no camera sees gets no gradient at all, in any parameter
    culled = (radii == 0).all(-1).all(0)
    assert culled[: 2 * k].all()
    for name in NAMES:
        assert (nat["grads"][name][culled] == 0).all(), name  # type: ignore[index]


def test_thousands_overlapping_one_pixel() -> None:
    scene = pile_scene(4)
    ref, nat = check_parity(scene)
    stats: dict[str, int] = {}
    rasterize(
        *scene.params(), scene.viewmats, scene.Ks, scene.width, scene.height, backend="native", stats=stats
    )
    # early termination happened: far fewer blends than pixels x intersecting Gaussians
    assert stats["blends"] < 0.5 * stats["intersections"] * 256
    assert ref["alpha"].max() > 0.999  # type: ignore[union-attr]


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_sh_degrees(degree: int) -> None:
    check_parity(random_scene(10 + degree, n=200, sh_degree=degree))


def test_sh_more_coefficients_than_degree() -> None:
    scene = random_scene(20, n=150, sh_degree=3)
    scene.sh_degree = 1
    check_parity(scene)


def test_three_cameras_backgrounds_partial_tiles() -> None:
    scene = random_scene(30, n=300, C=3, width=37, height=21)
    bgs = torch.tensor([[0.1, 0.2, 0.3], [1.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    check_parity(scene, backgrounds=bgs)


def test_expected_depth_mode() -> None:
    scene = random_scene(40, n=250)
    ref, nat = check_parity(scene, render_mode="RGB+ED")
    render = nat["render"]
    assert render.shape[-1] == 4  # type: ignore[union-attr]
    # expected depth lies within the visible depth range where the pixel is covered
    depths = nat["info"]["depths"]  # type: ignore[index]
    radii = nat["info"]["radii"]  # type: ignore[index]
    covered = nat["alpha"][..., 0] > 0.5  # type: ignore[index]
    for c in range(2):
        vis = (radii[c] > 0).any(-1)
        ed = render[c, ..., 3][covered[c]]  # type: ignore[index]
        assert ed.min() >= depths[c][vis].min() - 1e-3
        assert ed.max() <= depths[c][vis].max() + 1e-3


def test_background_gradient() -> None:
    scene = random_scene(50, n=100, C=2)
    out = {}
    for backend in ["torch", "native"]:
        bgs = torch.tensor([[0.3, 0.6, 0.9], [0.5, 0.5, 0.5]], requires_grad=True)
        render, _, _ = rasterize(
            *scene.params(), scene.viewmats, scene.Ks, scene.width, scene.height, backgrounds=bgs,
            backend=backend,
        )  # fmt: skip
        (render**2).sum().backward()
        out[backend] = bgs.grad
    assert rel_err(out["native"], out["torch"]) <= GRAD_REL_TOL


def test_absgrad_native() -> None:
    scene = random_scene(60, n=200)
    params = [p.clone().requires_grad_(True) for p in scene.params()]
    render, _, info = rasterize(
        *params, scene.viewmats, scene.Ks, scene.width, scene.height, backend="native", absgrad=True
    )
    info["means2d"].retain_grad()
    render.sum().backward()
    absgrad = info["means2d"].absgrad
    grad = info["means2d"].grad
    assert absgrad.shape == grad.shape
    assert (absgrad >= grad.abs() - 1e-6).all()
    assert (absgrad > grad.abs() + 1e-6).any()
    # AbsGS's statistic, per pixel: sum over the pixels of |d pixel / d means2d|, here from the torch
    # reference's autograd one pixel at a time (a small scene: 16x12 pixels)
    small = random_scene(60, n=120, C=1, width=16, height=12)
    ps = [p.clone().requires_grad_(True) for p in small.params()]
    r, _, inf = rasterize(*ps, small.viewmats, small.Ks, small.width, small.height, backend="native", absgrad=True)
    inf["means2d"].retain_grad()
    r.sum().backward()
    rr, _, ii = rasterize(*[p.clone().requires_grad_(True) for p in small.params()], small.viewmats, small.Ks,
                          small.width, small.height, backend="torch")
    want = torch.zeros_like(ii["means2d"])
    for y in range(small.height):
        for x in range(small.width):
            want += torch.autograd.grad(rr[0, y, x].sum(), ii["means2d"], retain_graph=True)[0].abs()
    assert float(want.abs().max()) > 0
    assert float((inf["means2d"].absgrad - want).abs().max()) <= 1e-5 * float(want.abs().max())


@pytest.mark.parametrize("degree", [1, 3])
def test_split_sh_bands_match_concatenated(degree: int) -> None:
    """``colors=sh0, sh_rest=shN`` (native, no concatenation, culled Gaussians skipped) equals the
    reference on ``cat([sh0, shN])``: values and the gradients of both halves."""
    scene = random_scene(40 + degree, n=300, C=3, width=37, height=29, sh_degree=3)
    scene.sh_degree = degree
    ref = run(scene, "torch")
    full = scene.colors.clone()
    sh0 = full[:, :1].clone().requires_grad_(True)
    shN = full[:, 1:].clone().requires_grad_(True)
    params = [p.clone().requires_grad_(True) for p in scene.params()[:4]]
    render, alpha, info = rasterize(
        *params, sh0, scene.viewmats, scene.Ks, scene.width, scene.height, sh_degree=degree,
        backend="native", sh_rest=shN,
    )  # fmt: skip
    assert (info["radii"] == 0).any(), "the scene should cull some Gaussians"
    g = torch.Generator().manual_seed(7)
    w_render = torch.randn(render.shape, generator=g)
    w_alpha = torch.randn(alpha.shape, generator=g)
    ((render * w_render).sum() + (alpha * w_alpha).sum()).backward()
    assert (render.detach() - ref["render"]).abs().max().item() <= FWD_TOL  # type: ignore[operator]
    g_ref = ref["grads"]["colors"]  # type: ignore[index]
    assert sh0.grad is not None and shN.grad is not None
    assert rel_err(torch.cat([sh0.grad, shN.grad], 1), g_ref) <= GRAD_REL_TOL
    nb = (degree + 1) ** 2
    assert torch.all(shN.grad[:, nb - 1:] == 0), "bands above the active degree get no gradient"
    for name, p in zip(NAMES[:4], params, strict=True):
        assert p.grad is not None
        assert rel_err(p.grad, ref["grads"][name]) <= GRAD_REL_TOL, name  # type: ignore[index]


def test_sh_rest_bad_shapes_are_clear_errors() -> None:
    scene = random_scene(50, n=20, sh_degree=3)
    sh0, shN = scene.colors[:, :1], scene.colors[:, 1:]
    base = (scene.means, scene.quats, scene.scales, scene.opacities)
    with pytest.raises(ValueError, match="sh_rest needs sh_degree"):
        rasterize(*base, sh0, scene.viewmats, scene.Ks, 8, 8, sh_rest=shN)
    with pytest.raises(ValueError, match="sh_rest must be"):
        rasterize(*base, sh0, scene.viewmats, scene.Ks, 8, 8, sh_degree=3, sh_rest=shN[:5])
    with pytest.raises(ValueError, match="K>=16"):
        rasterize(*base, sh0, scene.viewmats, scene.Ks, 8, 8, sh_degree=3, sh_rest=shN[:, :3])


def test_projection_culls_exactly_at_the_image_border() -> None:
    """Gaussians whose footprint just reaches, or just misses, the image (the native projection's
    early off-screen test before the covariance): the same radii and screen positions as the
    reference, Gaussian by Gaussian."""
    from radiant.render import native, reference

    g = torch.Generator().manual_seed(11)
    width, height = 40, 30
    vms, Ks = cameras(1, width, height)
    n = 4000
    # Screen positions in a band around the border, at depths 0.5..8, with log-uniform sizes.
    u = torch.rand(n, generator=g) * (width + 60) - 30
    v = torch.rand(n, generator=g) * (height + 60) - 30
    z = 0.5 + torch.rand(n, generator=g) * 7.5
    K = Ks[0]
    pc = torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    R, t = vms[0, :3, :3], vms[0, :3, 3]
    means = (pc - t) @ R  # camera -> world (R orthonormal)
    scales = torch.exp(torch.rand(n, 3, generator=g) * 6.0 - 6.0)
    quats = torch.randn(n, 4, generator=g)
    opac = torch.rand(n, generator=g) * 0.98 + 0.01
    args = (means, quats, scales, opac, vms, Ks, width, height, 0.3, 0.01, 1e10, 0.0)
    r_nat, m_nat, _, _ = native.project(*args)
    r_ref, m_ref, _, _ = reference.project(*args)
    assert torch.equal(r_nat, r_ref)
    vis = r_ref[..., 0] > 0
    assert 0.2 < vis.float().mean() < 0.9, "the band should hold both culled and visible Gaussians"
    assert torch.allclose(m_nat[vis], m_ref[vis], atol=1e-3)
