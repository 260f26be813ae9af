"""Native kernel: determinism across thread counts, errors, input validation."""

from __future__ import annotations

import pytest
import torch
from render_scenes import pile_scene, random_scene

from radiant.render import get_num_threads, native, native_library, native_loss, rasterize, set_num_threads


def fwd_bwd(scene: object, threads: int) -> list[torch.Tensor]:
    set_num_threads(threads)
    s = scene
    params = [p.clone().requires_grad_(True) for p in s.params()]  # type: ignore[attr-defined]
    render, alpha, info = rasterize(
        *params,
        s.viewmats,
        s.Ks,
        s.width,
        s.height,
        sh_degree=s.sh_degree,
        backend="native",  # type: ignore[attr-defined]
    )
    info["means2d"].retain_grad()
    g = torch.Generator().manual_seed(0)
    ((render * torch.randn(render.shape, generator=g)).sum() + alpha.sum()).backward()
    return [render.detach(), alpha.detach(), info["means2d"].grad] + [p.grad for p in params]


@pytest.mark.parametrize(
    "make", [lambda: random_scene(70, n=2000, C=2, width=70, height=50, sh_degree=2), lambda: pile_scene(71)]
)
def test_deterministic_across_thread_counts(make: object) -> None:
    scene = make()  # type: ignore[operator]
    before = get_num_threads()
    try:
        one = fwd_bwd(scene, 1)
        two = fwd_bwd(scene, 2)
        four = fwd_bwd(scene, 4)
        again = fwd_bwd(scene, 2)
    finally:
        set_num_threads(before)
    for a, b, c, d in zip(one, two, four, again, strict=True):
        assert torch.equal(a, b) and torch.equal(a, c) and torch.equal(a, d)


def test_missing_library_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: object) -> None:
    monkeypatch.setattr(native_library, "_lib", None)
    monkeypatch.setattr(native_library, "LIB_PATH", tmp_path / "missing.so")  # type: ignore[operator]
    with pytest.raises(RuntimeError, match="make native"):
        native_library.library()
    assert not native_library.is_available()


def test_stale_library_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: object) -> None:
    import os

    lib = tmp_path / "lib.so"  # type: ignore[operator]
    lib.write_bytes(b"")
    src = tmp_path / "raster.cpp"  # type: ignore[operator]
    src.write_text("// newer")
    os.utime(lib, (1_000_000, 1_000_000))
    monkeypatch.setattr(native_library, "_lib", None)
    monkeypatch.setattr(native_library, "LIB_PATH", lib)
    monkeypatch.setattr(native_library, "NATIVE_DIR", tmp_path)
    with pytest.raises(RuntimeError, match="older than its sources"):
        native_library.library()


def test_bad_inputs_raise_value_error() -> None:
    s = random_scene(80, n=20)
    with pytest.raises(ValueError, match="quats"):
        rasterize(s.means, s.quats[:, :3], s.scales, s.opacities, s.colors, s.viewmats, s.Ks, 8, 8)
    with pytest.raises(ValueError, match="SH coefficients"):
        rasterize(s.means, s.quats, s.scales, s.opacities, s.colors, s.viewmats, s.Ks, 8, 8, sh_degree=1)
    with pytest.raises(ValueError, match="backend"):
        rasterize(s.means, s.quats, s.scales, s.opacities, s.colors, s.viewmats, s.Ks, 8, 8, backend="x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="float32"):
        d = [t.double() for t in s.params()]
        rasterize(*d, s.viewmats.double(), s.Ks.double(), 8, 8, backend="native")
    with pytest.raises(ValueError, match="CUDA"):
        rasterize(*s.params(), s.viewmats, s.Ks, 8, 8, backend="gsplat")
    with pytest.raises(ValueError, match="threads"):
        set_num_threads(0)


def test_auto_is_native_on_cpu_and_empty_scene() -> None:
    s = random_scene(81, n=10)
    far = s.means + 1e12  # everything beyond the far plane
    render, alpha, info = rasterize(far, s.quats, s.scales, s.opacities, s.colors, s.viewmats, s.Ks, 20, 10)
    assert info["backend"] == "native"
    assert (info["radii"] == 0).all()
    assert render.abs().max() == 0 and alpha.abs().max() == 0
    assert info["radii"].dtype == torch.int32 and info["radii"].shape == (2, 10, 2)


def test_separable_blur_matches_conv2d() -> None:
    taps = torch.exp(-((torch.arange(11.0) - 5) ** 2) / 4.5)
    taps = taps / taps.sum()
    x = torch.rand(2, 3, 19, 23, requires_grad=True)
    y = native_loss.separable_blur(x, taps)
    kernel = (taps[:, None] * taps[None, :])[None, None]
    ref = torch.nn.functional.conv2d(x.reshape(6, 1, 19, 23), kernel, padding=5).reshape(2, 3, 19, 23)
    torch.testing.assert_close(y, ref, atol=1e-6, rtol=1e-5)
    w = torch.randn_like(y)
    (g_native,) = torch.autograd.grad((y * w).sum(), x)
    (g_ref,) = torch.autograd.grad((ref * w).sum(), x)
    torch.testing.assert_close(g_native, g_ref, atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="symmetric"):
        native_loss.separable_blur(x, torch.arange(5.0))


def test_zero_gaussians() -> None:
    for backend in ("native", "torch"):
        means = torch.zeros(0, 3, requires_grad=True)
        K = torch.tensor([[10.0, 0, 5], [0, 10, 5], [0, 0, 1]])[None]
        render, alpha, _ = rasterize(
            means, torch.zeros(0, 4), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0, 3), torch.eye(4)[None],
            K, 10, 10, backgrounds=torch.ones(1, 3), backend=backend,
        )  # fmt: skip
        render.sum().backward()
        assert torch.equal(render, torch.ones(1, 10, 10, 3)) and alpha.abs().max() == 0
        assert means.grad is not None and means.grad.shape == (0, 3)


@pytest.mark.parametrize("make", [lambda: random_scene(72, n=2000, C=2, width=70, height=50, sh_degree=2),
                                  lambda: random_scene(73, n=500, C=1, width=40, height=30, sh_degree=0)])
def test_visible_rows_are_the_gaussians_some_camera_saw(make: object) -> None:
    """``visible_rows`` (one native pass) is the torch expression on the radii of a rasterization,
    for one camera and for several; empty where no camera saw anything."""
    from radiant.render import visible_rows

    s = make()  # type: ignore[operator]
    _render, _alpha, info = rasterize(*s.params(), s.viewmats, s.Ks, s.width, s.height, sh_degree=s.sh_degree,
                                      backend="native")
    radii = info["radii"]
    assert 0 < int((radii > 0).all(-1).any(0).sum()) < radii.shape[1]  # some seen, some not
    for r in (radii, radii[:1], torch.cat([radii, radii.flip(1)])):
        want = torch.nonzero((r > 0).all(dim=-1).any(dim=0)).squeeze(1).to(torch.int32)
        got = visible_rows(r)
        assert got.dtype is torch.int32 and torch.equal(got, want)
        assert torch.equal(native.visible_rows(r), want)
    assert visible_rows(torch.zeros(2, 5, 2, dtype=torch.int32)).numel() == 0
    mixed = torch.tensor([[[0, 3], [2, 2], [4, 0]], [[0, 0], [0, 0], [1, 1]]], dtype=torch.int32)
    assert visible_rows(mixed).tolist() == [1, 2]  # a Gaussian counts where both its radii are above zero


def test_a_gaussian_whose_radius_passes_int32_still_covers_the_screen() -> None:
    """A huge Gaussian just past the near plane projects to a radius above 2^31 pixels: converted as
    is, that is undefined (INT_MIN on x86) and read as culled, so a Gaussian covering the whole
    screen was missing from the render. Its radius saturates now, as CUDA's conversion does."""
    W, H = 640, 480
    means = torch.tensor([[0.0, 0.0, 0.02]])
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    scales = torch.full((1, 3), 3.0e4)
    opacities = torch.tensor([0.9])
    colors = torch.tensor([[1.0, 0.5, 0.25]])
    viewmats = torch.eye(4)[None]
    Ks = torch.tensor([[[1000.0, 0.0, W / 2], [0.0, 1000.0, H / 2], [0.0, 0.0, 1.0]]])
    render, alpha, info = rasterize(means, quats, scales, opacities, colors, viewmats, Ks, W, H, backend="native")
    assert (info["radii"] > 0).all() and int(info["radii"].min()) > 10**9
    assert float(alpha[0, H // 2, W // 2, 0]) == pytest.approx(0.9, abs=1e-3)
    assert torch.allclose(render[0, H // 2, W // 2], 0.9 * colors[0], atol=1e-3)


def test_sh_colors_refuses_fewer_coefficients_than_its_degree_reads() -> None:
    """`native.sh_colors` called directly (rasterize checks first) with fewer SH bands than the
    degree reads: a clear error, not a read past the buffers (a segfault on a missing `rest`)."""
    from radiant.render import native

    means, viewmats = torch.zeros(5, 3), torch.eye(4)[None]
    with pytest.raises(ValueError, match=r"degree 3 needs 16 SH coefficients per Gaussian, got 4"):
        native.sh_colors(3, means, torch.randn(5, 4, 3), viewmats)
    with pytest.raises(ValueError, match=r"degree must be 0..3, got 4"):
        native.sh_colors(4, means, torch.randn(5, 25, 3), viewmats)
    assert native.sh_colors(1, means, torch.randn(5, 1, 3), viewmats, rest=torch.randn(5, 3, 3)).shape == (1, 5, 3)
