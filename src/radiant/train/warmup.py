"""A fresh process's one-time training costs, paid before its first job.

The first training job of a Python process runs slower than the same job run again: torch's
lazy initialisation of its operators and thread pools, the first calls into the native kernel,
and the allocator growing its heap. A real device has its software loaded and warm when a task
arrives, and the cost model (``radiant.runtime.calibration``) is fitted on warm jobs, so a role
that charged those costs to its first task would both mis-time it and put it on the critical path
(issue 12: the first device of a local run measured 1.6× its twin with the same image count).
:func:`warm_up` trains a throw-away model for a few steps on synthetic views, so the next job
starts warm; it touches no scene and no image of any device.
"""

from __future__ import annotations

import time

import numpy as np

from radiant.data.camera import Camera


def _synthetic_views(n: int, width: int, height: int) -> tuple[list[Camera], list[np.ndarray]]:
    """``n`` cameras side by side looking down +z at the origin, and noise images for them."""
    rng = np.random.default_rng(0)
    f = 0.8 * width
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    cams, images = [], []
    for i in range(n):
        viewmat = np.eye(4)
        viewmat[:3, 3] = [0.2 * (i - (n - 1) / 2), 0.0, 3.0]  # camera centres at z = -3
        cams.append(Camera(f"warm-up-{i}", K, viewmat, width, height))
        images.append(rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    return cams, images


def warm_up(num_threads: int | None = None, *, steps: int = 10) -> float:
    """Train a throw-away model ``steps`` steps (random initial points, two 64×48 noise views, the
    trainer's defaults otherwise) on ``num_threads`` threads; returns the seconds it took."""
    from radiant.train.config import TrainConfig
    from radiant.train.job import train_from_images

    if steps < 1:
        raise ValueError(f"warm_up: steps must be at least 1, got {steps}")
    t0 = time.perf_counter()
    cams, images = _synthetic_views(2, 64, 48)
    train_from_images(cams, images, TrainConfig(iters=steps, num_threads=num_threads), init="random",
                      random_points=500)
    return time.perf_counter() - t0
