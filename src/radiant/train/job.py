"""A device's job, written once: initial points → model from points → training views → training.

:func:`train_from_images` is what a device does with its own images (``radiant.runtime``), what
the centralized baseline does with all of them (``radiant.experiments.fusion``), what
``radiant train`` and the trainer benchmark do, and what the profiling measures. The initial
points come from SfM on the same images (``radiant.sfm.initialize_points`` or another
initializer with its signature), from given sparse points, or are sampled at random in the
camera frusta.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from radiant.data import Camera
from radiant.gaussians import GaussianModel
from radiant.train.checkpoint import initial_model_from_checkpoint
from radiant.train.config import TrainConfig, training_device
from radiant.train.trainer import ProgressFn, TrainResult, TrainView, scene_extent_of, train_gaussians

if TYPE_CHECKING:
    from radiant.sfm import InitResult

InitKind = Literal["sfm", "sparse", "random"]
INIT_KINDS: tuple[InitKind, ...] = ("sfm", "sparse", "random")


@dataclass
class TrainedModel:
    """What a training job produced and what it took."""

    model: GaussianModel
    """The trained model (detached, CPU); empty when there was nothing to train (see ``message``)."""
    init_method: str
    """How the initial points were made: ``sfm`` or ``fallback`` (the initializer's own word),
    ``sparse``, ``random``, or ``checkpoint`` (a resumed run's saved initial model)."""
    n_points: int
    """Initial points (= initial Gaussians)."""
    init_s: float
    """Wall time of the initialisation (0 for given points)."""
    train_s: float
    """Wall time of the optimisation loop (summed over resumed segments; 0 if nothing was trained)."""
    steps: int
    init_message: str
    """The initializer's account of what it did ("" for given points)."""
    scene_extent: float
    message: str = ""
    """Why the model is empty ("" when training ran and left Gaussians)."""
    result: TrainResult | None = None
    """The trainer's result (history, densification statistics); None when nothing was trained."""
    init_result: InitResult | None = None
    """The initializer's result for ``init="sfm"``."""

    @property
    def history(self) -> list[dict[str, Any]]:
        """Per-step records of the trainer (empty when nothing was trained)."""
        return self.result.history if self.result is not None else []


def _as_float_image(image: np.ndarray) -> torch.Tensor:
    """[H, W, 3] float32 in [0, 1] as a tensor (sharing memory when it already is one)."""
    arr = np.asarray(image)
    if arr.dtype == np.uint8:
        arr = arr.astype(np.float32) / np.float32(255.0)
    return torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))


def _random_points(cameras: Sequence[Camera], images: Sequence[np.ndarray], n: int, reference: np.ndarray | None,
                   seed: int) -> tuple[np.ndarray, np.ndarray, str]:
    from radiant.sfm import estimate_depth_range, sample_frusta

    if n <= 0:
        raise ValueError(f"random initialisation needs a positive number of points, got {n}")
    ref = None if reference is None or len(reference) == 0 else np.asarray(reference)
    depth, source = estimate_depth_range(cameras, ref)
    pts, cols = sample_frusta(cameras, images, n, depth, np.random.default_rng(seed))
    return pts, cols, f"uniform in the camera frusta at depths {depth[0]:.3g}..{depth[1]:.3g} (from {source})"


def train_from_images(
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    config: TrainConfig,
    *,
    init: InitKind = "sfm",
    sfm_options: Mapping[str, object] | None = None,
    initializer: Callable[..., InitResult] | None = None,
    init_cameras: Sequence[Camera] | None = None,
    init_images: Sequence[np.ndarray] | None = None,
    points: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    random_points: int = 10_000,
    scene_extent: float | None = None,
    progress: bool | ProgressFn = False,
    resume: Path | str | None = None,
    until: int | None = None,
) -> TrainedModel:
    """Initialise and train one model on ``images`` taken by ``cameras`` (each [H, W, 3], float32
    in [0, 1] or uint8).

    ``init``: ``"sfm"`` calls ``initializer(cameras, images, **sfm_options)`` (default
    :func:`radiant.sfm.initialize_points`; the options are passed as given), or on
    ``init_cameras``/``init_images`` where given: the same views at the size SfM needs (a device
    trains at 1/4 size but matches features at up to 1600 px, ``radiant.sfm.resolution``; the
    points are in world coordinates, so they seed training at any size); ``"sparse"`` starts
    from ``points`` [P, 3] with ``colors`` [P, 3]; ``"random"`` samples ``random_points`` points in
    the camera frusta (seeded by ``config.seed``) at depths estimated from ``points`` if given,
    else from the cameras. ``scene_extent``: default :func:`scene_extent_of` the cameras.
    ``resume``: a checkpoint of this same run; its saved initial model is used and no
    initialisation runs. ``progress``, ``resume`` and ``until`` as in :func:`train_gaussians`.

    No cameras, or an initialisation that gives no points, is not an error: the result holds an
    empty model and ``message`` says why (a device that fails still reports).
    """
    if len(cameras) != len(images):
        raise ValueError(f"{len(cameras)} cameras but {len(images)} images")
    if init not in INIT_KINDS:
        raise ValueError(f"unknown initialisation {init!r} (one of {', '.join(INIT_KINDS)})")
    if (init_cameras is None) != (init_images is None):
        raise ValueError("init_cameras and init_images go together: give both or neither")
    if init_cameras is not None and init_images is not None:
        if len(init_cameras) != len(init_images):
            raise ValueError(f"{len(init_cameras)} initialisation cameras but {len(init_images)} images")
        if [c.name for c in init_cameras] != [c.name for c in cameras]:
            raise ValueError("init_cameras must be the training cameras' views, in the same order")
    training_device(config)  # a gsplat run without a CUDA device is refused before the initialisation
    extent = scene_extent_of(cameras) if scene_extent is None else float(scene_extent)
    init_result: InitResult | None = None
    init_message = ""
    t0 = time.perf_counter()
    if resume is not None:
        model = initial_model_from_checkpoint(resume)
        method, n_points = "checkpoint", len(model)
    else:
        if not cameras:
            return TrainedModel(GaussianModel.empty(config.sh_degree), init, 0, 0.0, 0.0, 0, "", extent,
                                "empty model: no cameras")
        if init == "sfm":
            init_fn: Callable[..., InitResult]
            if initializer is None:
                from radiant.sfm import initialize_points as init_fn
            else:
                init_fn = initializer
            sfm_cameras = cameras if init_cameras is None else init_cameras
            sfm_images = images if init_images is None else init_images
            init_result = init_fn(list(sfm_cameras), list(sfm_images), **dict(sfm_options or {}))
            pts, cols = init_result.points, init_result.colors
            method, init_message = str(init_result.method), str(init_result.message)
        elif init == "sparse":
            if points is None or colors is None:
                raise ValueError("init='sparse' needs the initial points and their colours")
            pts, cols, method = points, colors, "sparse"
        else:
            pts, cols, init_message = _random_points(cameras, images, random_points, points, config.seed)
            method = "random"
        pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
        n_points = len(pts)
        if n_points == 0:
            return TrainedModel(GaussianModel.empty(config.sh_degree), method, 0, time.perf_counter() - t0, 0.0, 0,
                                init_message, extent, f"empty model: initialisation gave no points ({init_message})",
                                init_result=init_result)
        model = GaussianModel.from_points(pts, cols, sh_degree=config.sh_degree)
    init_s = time.perf_counter() - t0
    views = [TrainView(c, _as_float_image(im)) for c, im in zip(cameras, images, strict=True)]
    result = train_gaussians(model, views, config, scene_extent=extent, progress=progress, resume=resume,
                             until=until)
    trained = result.model.detach()
    return TrainedModel(trained, method, n_points, init_s, float(result.seconds), int(result.steps), init_message,
                        extent, "" if len(trained) else "training left no Gaussians", result, init_result)
