"""Native fused SSIM (``radiant.render.native_loss.fused_ssim``) against torch compositions."""

from __future__ import annotations

import pytest
import torch

from radiant.metrics.image import gaussian_window_1d
from radiant.metrics.image import ssim as metrics_ssim
from radiant.render import native_library, native_loss

pytestmark = pytest.mark.skipif(not native_library.is_available(), reason="native library not built")

C1, C2 = 0.01**2, 0.03**2


def torch_ssim_same(x: torch.Tensor, y: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """Zero-padded ('same') SSIM of [..., H, W, C] images with a 2-D conv2d, the oracle."""
    *lead, H, W, C = x.shape
    k = torch.outer(taps, taps)[None, None].to(x.dtype)
    R = taps.numel() // 2

    def blur(t: torch.Tensor) -> torch.Tensor:
        p = t.reshape(-1, H, W, C).permute(0, 3, 1, 2).reshape(-1, 1, H, W)
        return torch.nn.functional.conv2d(p, k, padding=R)

    mu1, mu2 = blur(x), blur(y)
    s11, s22, s12 = blur(x * x) - mu1**2, blur(y * y) - mu2**2, blur(x * y) - mu1 * mu2
    m = ((2 * mu1 * mu2 + C1) * (2 * s12 + C2)) / ((mu1**2 + mu2**2 + C1) * (s11 + s22 + C2))
    return m.reshape(*lead, C, H, W).mean(dim=(-3, -2, -1))


@pytest.mark.parametrize("shape", [(37, 29, 3), (2, 24, 40, 3), (16, 16, 1)])
def test_fused_ssim_same_matches_torch(shape: tuple[int, ...]) -> None:
    g = torch.Generator().manual_seed(1)
    x = torch.rand(shape, generator=g, dtype=torch.float64)
    y = (x + 0.2 * torch.randn(shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    taps = gaussian_window_1d(dtype=torch.float64)
    xr = x.clone().requires_grad_()
    ref = torch_ssim_same(xr, y, taps)
    (ref * torch.arange(1, ref.numel() + 1, dtype=ref.dtype).reshape(ref.shape)).sum().backward()
    xf = x.float().requires_grad_()
    out = native_loss.fused_ssim(xf, y.float(), taps.float(), C1, C2, crop=0)
    assert out.shape == ref.shape
    assert torch.allclose(out.double(), ref.detach(), atol=1e-5)
    (out * torch.arange(1, out.numel() + 1, dtype=out.dtype).reshape(out.shape)).sum().backward()
    assert xf.grad is not None and xr.grad is not None
    err = (xf.grad.double() - xr.grad).abs().max() / xr.grad.abs().max()
    assert err < 1e-4


def test_fused_ssim_valid_matches_metrics_ssim() -> None:
    g = torch.Generator().manual_seed(2)
    x = torch.rand(2, 30, 45, 3, generator=g, dtype=torch.float64)
    y = torch.rand(2, 30, 45, 3, generator=g, dtype=torch.float64)
    taps = gaussian_window_1d(dtype=torch.float64)
    xr = x.clone().requires_grad_()
    ref = metrics_ssim(xr, y)  # float64: the pure-torch path
    ref.sum().backward()
    xf = x.float().requires_grad_()
    out = native_loss.fused_ssim(xf, y.float(), taps.float(), C1, C2, crop=5)
    assert torch.allclose(out.double(), ref.detach(), atol=1e-5)
    out.sum().backward()
    assert xf.grad is not None and xr.grad is not None
    assert (xf.grad.double() - xr.grad).abs().max() / xr.grad.abs().max() < 1e-4


def test_fused_ssim_thread_count_independent() -> None:
    g = torch.Generator().manual_seed(3)
    x = torch.rand(3, 40, 50, 3, generator=g)
    y = torch.rand(3, 40, 50, 3, generator=g)
    taps = gaussian_window_1d()
    before = native_library.get_num_threads()
    outs = []
    try:
        for n in (1, 2, 4):
            native_library.set_num_threads(n)
            xr = x.clone().requires_grad_()
            o = native_loss.fused_ssim(xr, y, taps, C1, C2, crop=0)
            o.sum().backward()
            assert xr.grad is not None
            outs.append((o.detach(), xr.grad))
    finally:
        native_library.set_num_threads(before)
    for o, gr in outs[1:]:
        assert torch.equal(o, outs[0][0]) and torch.equal(gr, outs[0][1])


def test_fused_ssim_rejects_bad_input() -> None:
    taps = gaussian_window_1d()
    x = torch.rand(20, 20, 3)
    with pytest.raises(ValueError, match="shapes"):
        native_loss.fused_ssim(x, torch.rand(20, 21, 3), taps, C1, C2, 0)
    with pytest.raises(ValueError, match="reference"):
        native_loss.fused_ssim(x, torch.rand(20, 20, 3, requires_grad=True), taps, C1, C2, 0)
    with pytest.raises(ValueError, match="symmetric"):
        native_loss.fused_ssim(x, x, torch.tensor([0.2, 0.3, 0.5]), C1, C2, 0)
    with pytest.raises(ValueError, match="crop"):
        native_loss.fused_ssim(x, x, taps, C1, C2, 10)


@pytest.mark.parametrize("crop", [0, 5, 16, 20, 25])
def test_fused_ssim_of_a_cropped_map_and_its_gradient_match_torch(crop: int) -> None:
    """The mean SSIM over the map less ``crop`` pixels each side, against the zero-padded map cropped
    the same in torch; the gradient too (beyond three radii of crop the top rows' gradient was left
    unwritten: whatever the buffer held)."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(64, 64, 3, generator=g, dtype=torch.float64)
    y = (x + 0.3 * torch.randn(64, 64, 3, generator=g, dtype=torch.float64)).clamp(0, 1)
    taps = gaussian_window_1d(dtype=torch.float64)
    R = taps.numel() // 2
    k = torch.outer(taps, taps)[None, None]

    def blur(t: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.conv2d(t.permute(2, 0, 1)[:, None], k, padding=R)[:, 0].permute(1, 2, 0)

    xr = x.clone().requires_grad_()
    mu1, mu2 = blur(xr), blur(y)
    s11, s22, s12 = blur(xr * xr) - mu1**2, blur(y * y) - mu2**2, blur(xr * y) - mu1 * mu2
    m = ((2 * mu1 * mu2 + C1) * (2 * s12 + C2)) / ((mu1**2 + mu2**2 + C1) * (s11 + s22 + C2))
    ref = m[crop:64 - crop, crop:64 - crop].mean()
    ref.backward()
    for _ in range(2):  # a second time on a fresh buffer that held other values
        xf = x.float().requires_grad_()
        out = native_loss.fused_ssim(xf, y.float(), taps.float(), C1, C2, crop=crop)
        assert abs(float(out.detach()) - float(ref.detach())) < 1e-5
        out.backward()
        assert xf.grad is not None and torch.isfinite(xf.grad).all()
        assert float((xf.grad.double() - xr.grad).abs().max() / xr.grad.abs().max()) < 1e-4
