"""The training loss: the fused native SSIM equals the reference metric."""

import torch

from radiant.metrics import ssim
from radiant.train.losses import fast_ssim, photometric_loss


def test_fast_ssim_matches_reference_metric_and_gradients():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 40, 52, 3, generator=g, requires_grad=True)
    y = torch.rand(2, 40, 52, 3, generator=g)
    a = fast_ssim(x, y)
    (ga,) = torch.autograd.grad(a.sum(), x)
    b = ssim(x, y)
    (gb,) = torch.autograd.grad(b.sum(), x)
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(ga, gb, atol=1e-5, rtol=1e-3)
    # float64 takes the reference path and is exact
    assert torch.equal(fast_ssim(x.double(), y.double()), ssim(x.double(), y.double()))


def test_photometric_loss_is_eqn4():
    g = torch.Generator().manual_seed(1)
    x, y = torch.rand(30, 30, 3, generator=g), torch.rand(30, 30, 3, generator=g)
    loss, l1, s = photometric_loss(x, y, 0.2)
    assert torch.allclose(l1, (x - y).abs().mean())
    assert torch.allclose(loss, 0.8 * l1 + 0.2 * (1 - ssim(x, y)), atol=1e-6)


def test_photometric_loss_native_matches_torch_composition_and_gradient():
    """The fused native L1 + SSIM (one pass, SSIM gradient formed in the forward) against the
    pure-torch loss on float64 copies: value and gradient, single and batched images."""
    g = torch.Generator().manual_seed(2)
    for shape in [(37, 45, 3), (2, 24, 31, 3)]:
        y = torch.rand(shape, generator=g)
        x = (y + 0.1 * torch.randn(shape, generator=g)).clamp(0, 1)
        x[..., :3, :4, :] = y[..., :3, :4, :]  # equal pixels: the L1 gradient there is 0, as torch's
        xn = x.clone().requires_grad_()
        loss, l1, s = photometric_loss(xn, y, 0.2)
        loss.backward()
        xr = x.double().requires_grad_()
        ref = 0.8 * (xr - y.double()).abs().mean() + 0.2 * (1 - ssim(xr, y.double()).mean())
        ref.backward()
        assert abs(loss.item() - ref.item()) < 1e-6
        assert abs(l1.item() - (x - y).abs().mean().item()) < 1e-6
        assert xn.grad is not None and xr.grad is not None
        err = (xn.grad.double() - xr.grad).abs().max() / xr.grad.abs().max()
        assert err < 1e-4, err
