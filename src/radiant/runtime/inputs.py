"""What a run refuses before any work: inputs that would otherwise fail only after every device had
trained, or inside each device as a failure past its retries (docs/hierarchy.md, "What is refused
before any work")."""

from __future__ import annotations

from collections.abc import Sequence

from radiant.data.images import ImageLoader
from radiant.data.scene import Scene
from radiant.runtime.config import RunConfig


def check_run_inputs(cfg: RunConfig, scene: Scene, loader: ImageLoader, train_names: Sequence[str], *,
                     test_views: bool = True) -> None:
    """ValueError, one line naming the problem, for: a run folder or profile cache that cannot be a
    folder (a file there, or above it); no training views; no test views (when the run
    will evaluate, ``test_views``); an image smaller than the SSIM window at ``cfg.downscale`` (the
    sizes ``loader`` gives); and, where the devices run on this machine, an ``--images-root`` folder
    that does not exist or ``--backend gsplat`` without a CUDA GPU."""
    from radiant._atomic import check_output

    check_output(cfg.out, "--out", folder=True)
    if cfg.profile_cache is not None:  # written once the calibration is done
        check_output(cfg.profile_cache, "--profile-cache", folder=True)
    if not train_names:
        raise ValueError(f"{cfg.scene}: the scene has no training views")
    if test_views and not scene.test_cameras:
        raise ValueError(f"{cfg.scene}: the scene has no test views to evaluate on (its split holds "
                         f"none); a run scores its global model on them")
    from radiant.metrics.image import SSIM_WIN_SIZE

    small = min((loader.camera(c.name) for c in scene.cameras), key=lambda c: min(c.width, c.height))
    if min(small.width, small.height) < SSIM_WIN_SIZE:
        raise ValueError(f"{cfg.scene}: at --downscale {cfg.downscale:g} image {small.name} is {small.width}x"
                         f"{small.height} px; training and evaluation need at least {SSIM_WIN_SIZE}x"
                         f"{SSIM_WIN_SIZE} (the SSIM window): use a smaller --downscale")
    if cfg.executor == "ray" and cfg.address is not None:
        return  # the devices' folders and GPUs are on their own machines
    for device, folder in cfg.image_roots.items():
        if not folder.is_dir():
            raise ValueError(f"--images-root {device}={folder}: no such folder on this machine")
    if cfg.backend == "gsplat":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("--backend gsplat needs a CUDA GPU, and this machine has none "
                             "(use --backend native or auto)")
