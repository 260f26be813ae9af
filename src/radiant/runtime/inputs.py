"""What a run refuses before any work: inputs that would otherwise fail only after every device had
trained, or inside each device as a failure past its retries (docs/hierarchy.md, "What is refused
before any work")."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from radiant.data.images import ImageLoader
from radiant.data.scene import Scene
from radiant.runtime.config import RunConfig

#: What a run folder holds at its top (``runtime.pipeline``, ``runtime.extend``): a folder with any of
#: them is a run to continue; one with other entries only is somebody else's folder.
RUN_FOLDER_ENTRIES = frozenset({"plan.json", "latency.json", "metrics.json", "global.ply", "report.md", "plan.png",
                                "latency.png", "convergence.png", "edge_models", "devices", "edges", "cloud"})


def check_run_folder(out: Path, option: str = "--out") -> None:
    """ValueError unless ``out`` is new, empty, or a run folder (:data:`RUN_FOLDER_ENTRIES`): a run
    writes its files beside whatever is there and replaces those of the same names, so a folder
    that holds only other files is refused rather than mixed into (hidden entries do not count).
    ``radiant run`` and ``radiant extend`` check their ``--out``; the demo and the experiments
    lay out their own folders (the demo's scene sits in its run folder)."""
    if not out.is_dir():
        return
    others = sorted(e.name for e in out.iterdir() if not e.name.startswith("."))
    if others and not RUN_FOLDER_ENTRIES.intersection(others):
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise ValueError(f"{option} {out}: the folder holds other files ({shown}) and no run; give a new or "
                         "empty folder, or a run folder to continue its run")


def check_run_inputs(cfg: RunConfig, scene: Scene, loader: ImageLoader, train_names: Sequence[str], *,
                     test_views: bool = True) -> None:
    """ValueError, one line naming the problem, for: a run folder or profile cache that cannot be a
    folder (a file there, or above it); no training views; no test views (when the run
    will evaluate, ``test_views``); an image smaller than the SSIM window at ``cfg.downscale`` (the
    sizes ``loader`` gives); and, where the devices run on this machine, an ``--images-root`` folder
    that does not exist. (``--backend gsplat`` is refused by :class:`~radiant.runtime.config.RunConfig`:
    the roles train and fuse on the CPU.)"""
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
