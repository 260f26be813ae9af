"""LPIPS: the 'weights absent' branch never constructs or downloads; the compute path runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import radiant.metrics.perceptual as perceptual
from radiant.metrics import LPIPS, image_metrics, lpips_available, lpips_or_none, lpips_vgg


@pytest.fixture
def empty_torch_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.setattr(perceptual, "_shared", None)
    return tmp_path / "torch_home"


def test_absent_backbone_gives_none_with_reason(
    empty_torch_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import lpips

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("LPIPS must not be constructed when the backbone weights are absent")

    monkeypatch.setattr(lpips, "LPIPS", forbidden)
    ok, reason = lpips_available()
    assert not ok
    assert str(empty_torch_home) in reason and "vgg16-397923af.pth" in reason
    x = torch.rand(2, 32, 32, 3)
    assert lpips_vgg(x, x) is None
    value, why = lpips_or_none(x, x)
    assert value is None and why == reason
    m = image_metrics(x, x)
    assert m["lpips"] is None and m["lpips_reason"] == reason
    with pytest.raises(ValueError, match="LPIPS unavailable"):
        LPIPS()
    assert not (empty_torch_home / "hub" / "checkpoints").exists()  # nothing was downloaded


def test_present_backbone_file_is_detected(empty_torch_home: Path) -> None:
    ckpt = empty_torch_home / "hub" / "checkpoints" / "vgg16-397923af.pth"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")
    assert perceptual.vgg16_backbone_path() == ckpt
    assert lpips_available() == (True, "ok")


def test_missing_lpips_package_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(perceptual, "lpips_linear_weights_path", lambda: None)
    ok, reason = lpips_available()
    assert not ok and "not installed" in reason


def test_random_backbone_compute_path(empty_torch_home: Path) -> None:
    metric = LPIPS(random_backbone=True)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.random((2, 32, 40, 3)).astype(np.float32))
    y = torch.from_numpy(rng.random((2, 32, 40, 3)).astype(np.float32))
    d = metric(x, y)
    assert d.shape == (2,)
    assert torch.isfinite(d).all() and (d > 0).all()
    # the same network called by hand, on [N, 3, H, W] images in [-1, 1] (what normalize=True makes of
    # [0, 1]): the wrapper's layout and range conversions, checked against lpips's own convention
    want = metric.net(x.permute(0, 3, 1, 2) * 2 - 1, y.permute(0, 3, 1, 2) * 2 - 1).reshape(2)
    assert torch.allclose(d, want, rtol=1e-5, atol=1e-7)
    assert torch.allclose(metric(x, x), torch.zeros(2), atol=1e-6)
    single = metric(x[0], y[0])
    assert single.shape == () and float(single) == pytest.approx(float(d[0]), rel=1e-4)
    with pytest.raises(ValueError, match="at least 16x16"):
        metric(torch.rand(8, 8, 3), torch.rand(8, 8, 3))
    assert not (empty_torch_home / "hub" / "checkpoints").exists()
