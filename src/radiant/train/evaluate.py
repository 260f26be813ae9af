"""Rendering a trained model at given cameras, and its image metrics against reference images.

The pixel rule that makes ``radiant render`` and ``radiant eval`` agree: a render is a float image
in [0, 1]; both commands quantise it to 8 bits as ``round(clamp(x, 0, 1) · 255)`` (:func:`to_uint8`).
``render`` writes exactly those bytes as PNG, and ``evaluate`` computes its metrics on
``to_uint8(render) / 255`` (against the reference image, which is read from 8-bit files anyway).
So the metrics of the PNGs that ``render`` wrote equal the metrics ``evaluate`` reports.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from radiant.data import Camera
from radiant.errors import raise_lost_interrupt
from radiant.gaussians import GaussianModel
from radiant.train.config import gsplat_device

RENDER_BATCH = 4
"""Cameras rasterised together (same image size); bounds memory for big models and images."""


def to_uint8(image: Tensor) -> np.ndarray:
    """[..., H, W, 3] float in [0, 1] -> uint8 with ``round(clamp(x, 0, 1) · 255)``."""
    x = image.detach().to("cpu", torch.float32).clamp(0.0, 1.0) * 255.0
    return torch.round(x).to(torch.uint8).numpy()


def quantized(image: Tensor) -> Tensor:
    """The float image an 8-bit PNG of ``image`` holds: ``to_uint8(image) / 255``."""
    return torch.from_numpy(to_uint8(image).astype(np.float32) / 255.0)


def _background(background: Sequence[float]) -> Tensor:
    bg = torch.as_tensor(np.asarray(background, dtype=np.float32)).reshape(-1)
    if bg.shape != (3,):
        raise ValueError(f"background must be an RGB triple, got {background!r}")
    return bg


@torch.no_grad()
def iter_renders(
    model: GaussianModel,
    cameras: Sequence[Camera],
    background: Sequence[float] = (0.0, 0.0, 0.0),
    backend: str = "auto",
    batch: int = RENDER_BATCH,
) -> Iterator[tuple[Camera, Tensor]]:
    """Yield ``(camera, render [H, W, 3] float)`` per camera, rasterising runs of same-size cameras
    together. With ``backend="gsplat"`` the model is rendered on the CUDA device and the renders come
    back to the CPU (as a model trained there does: :func:`radiant.train.config.training_device`)."""
    from radiant.render import rasterize

    if len(model) == 0:
        for cam in cameras:
            yield cam, _background(background).expand(cam.height, cam.width, 3).clone()
        return
    device = gsplat_device("renders") if backend == "gsplat" else model.means.device
    model = model.to(device)
    bg = _background(background).to(device)
    means, quats = model.means, model.quats
    scales, opac = model.activated_scales(), model.activated_opacities()
    colors = model.colors()
    i = 0
    while i < len(cameras):
        raise_lost_interrupt()  # a Ctrl-C the last batch's finalisers swallowed (radiant.errors)
        group = [cameras[i]]
        while (len(group) < batch and i + len(group) < len(cameras)
               and (cameras[i + len(group)].width, cameras[i + len(group)].height)
               == (group[0].width, group[0].height)):
            group.append(cameras[i + len(group)])
        viewmats = torch.stack([torch.as_tensor(c.viewmat, dtype=torch.float32) for c in group]).to(device)
        Ks = torch.stack([torch.as_tensor(c.K, dtype=torch.float32) for c in group]).to(device)
        renders, _alpha, _info = rasterize(
            means, quats, scales, opac, colors, viewmats, Ks, group[0].width, group[0].height,
            sh_degree=model.sh_degree, backgrounds=bg.expand(len(group), 3).contiguous(), backend=backend)  # type: ignore[arg-type]  # validated by rasterize
        for cam, img in zip(group, renders, strict=True):
            yield cam, img.clamp(0.0, 1.0).cpu()
        i += len(group)


@torch.no_grad()
def render_views(
    model: GaussianModel,
    cameras: Sequence[Camera],
    background: Sequence[float] = (0.0, 0.0, 0.0),
    backend: str = "auto",
) -> Tensor:
    """Renders [C, H, W, 3] (float, clamped to [0, 1]) of ``model`` at ``cameras``, which must share one size."""
    if not cameras:
        raise ValueError("render_views: no cameras given")
    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) > 1:
        raise ValueError(f"render_views: cameras have different image sizes {sorted(sizes)}; "
                         "render them separately (or use iter_renders)")
    return torch.stack([img for _cam, img in iter_renders(model, cameras, background, backend)])


def _as_image(a: Any, name: str, cam: Camera) -> Tensor:
    t = torch.from_numpy(a.astype(np.float32) / 255.0) if isinstance(a, np.ndarray) and a.dtype == np.uint8 \
        else torch.as_tensor(np.asarray(a, dtype=np.float32) if not isinstance(a, Tensor) else a).float()
    if tuple(t.shape) != (cam.height, cam.width, 3):
        raise ValueError(f"reference image {name!r} has shape {tuple(t.shape)}, camera expects "
                         f"{(cam.height, cam.width, 3)}")
    return t.clamp(0.0, 1.0)


@torch.no_grad()
def evaluate(
    model: GaussianModel,
    cameras: Sequence[Camera],
    images: Sequence[Any],
    background: Sequence[float] = (0.0, 0.0, 0.0),
    backend: str = "auto",
    with_lpips: bool = True,
) -> dict[str, Any]:
    """PSNR, SSIM and LPIPS of ``model`` rendered at ``cameras`` against ``images`` ([H, W, 3], [0, 1] or uint8).

    Renders are quantised to 8 bits first (the rule in this module's docstring). Returns
    ``{"psnr", "ssim", "lpips", "lpips_reason", "n_views", "views": [{"name", "psnr", "ssim", "lpips"}]}``;
    the summary figures are means over views; ``lpips`` is None (with ``lpips_reason``) when the LPIPS
    weights are unavailable.
    """
    from radiant.metrics import lpips_or_none, psnr, ssim

    if len(cameras) != len(images):
        raise ValueError(f"evaluate: {len(cameras)} cameras but {len(images)} images")
    if not cameras:
        raise ValueError("evaluate: no views to evaluate")
    refs = {cam.name: _as_image(img, cam.name, cam) for cam, img in zip(cameras, images, strict=True)}
    views: list[dict[str, Any]] = []
    reason: str | None = None
    for cam, render in iter_renders(model, cameras, background, backend):
        pred = quantized(render)
        gt = refs[cam.name]
        entry: dict[str, Any] = {"name": cam.name, "psnr": float(psnr(pred, gt)), "ssim": float(ssim(pred, gt))}
        lp = None
        if with_lpips:
            value, why = lpips_or_none(pred, gt)
            lp = None if value is None else float(value)
            reason = reason or why
        else:
            reason = "not requested"
        entry["lpips"] = lp
        views.append(entry)
    lpips_values = [v["lpips"] for v in views]
    return {
        "psnr": float(np.mean([v["psnr"] for v in views])),
        "ssim": float(np.mean([v["ssim"] for v in views])),
        "lpips": float(np.mean(lpips_values)) if all(x is not None for x in lpips_values) else None,
        "lpips_reason": None if all(x is not None for x in lpips_values) else reason,
        "n_views": len(views),
        "views": views,
    }
