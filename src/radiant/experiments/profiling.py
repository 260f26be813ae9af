"""Measured cost points for planning profiles: device init/train time and model size against the
number of images k, and the edge aggregation time for k cameras (on this host).

For each k a device-like job runs for real: the k training images of the scene nearest to a
fixed spot (a compact patch, as a device's run of cameras is) are initialised with SfM
(``radiant.sfm.initialize_points``) and trained with the real trainer; the model's bytes are
its parameter bytes; then the edge aggregation of that model over its k cameras (synthetic
views + retraining for ``epochs`` epochs) is timed. ``radiant profile`` fits cost functions to
these points.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _patch(xy: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` cameras nearest the median camera position (a compact patch)."""
    centre = np.median(xy, axis=0)
    return np.argsort(np.linalg.norm(xy - centre, axis=1), kind="stable")[:k]


def measure_points(
    scene_dir: str | Path,
    counts: Sequence[int],
    steps_scaler: float,
    *,
    epochs: int = 10,
    downscale: float = 1.0,
    iters: int = 20_000,
    seed: int = 0,
    num_threads: int | None = None,
    schedule: str = "short",
    log: Callable[[str], None] | None = None,
) -> dict[str, list[float]]:
    """``schedule``: ``"short"`` (densify every 100 actual steps, as ``radiant experiment fusion``
    and ``radiant demo`` train devices; see ``radiant.runtime.executor.short_schedule``) or
    ``"paper"`` (every 3DGS step count scaled by ``steps_scaler``).

    ``{"k": [...], "train_s": [...], "init_s": [...], "model_bytes": [...], "aggregate_s": [...]}``,
    one entry per count in ``counts`` (ValueError if a count exceeds the scene's training images)."""
    from radiant.aggregate.retrain import AggregateConfig, AggregationPart, aggregate_models
    from radiant.data import load_scene
    from radiant.data.images import ImageLoader
    from radiant.runtime.config import short_schedule
    from radiant.train import TrainConfig, train_from_images

    scene = load_scene(scene_dir)
    loader = ImageLoader(scene, downscale)
    train = scene.train_cameras
    if schedule not in ("short", "paper"):
        raise ValueError(f"unknown training schedule {schedule!r} (short or paper)")
    ks = [int(k) for k in counts]
    if not ks or min(ks) < 1:
        raise ValueError(f"{scene_dir}: profile counts must be positive integers, got {list(counts)}")
    if max(ks) > len(train):
        raise ValueError(f"{scene_dir}: a count of {max(ks)} images exceeds the scene's {len(train)} training images")
    xy = scene.ground_xy(train)
    bg = (float(scene.background[0]), float(scene.background[1]), float(scene.background[2]))
    out: dict[str, list[float]] = {"k": [], "train_s": [], "init_s": [], "model_bytes": [], "aggregate_s": []}
    for k in ks:
        names = [train[i].name for i in _patch(xy, k)]
        cams = [loader.camera(n) for n in names]
        images = [loader.load(n) for n in names]
        extra: dict[str, Any] = dict(short_schedule(iters, steps_scaler)) if schedule == "short" else {}
        cfg = TrainConfig(iters=iters, steps_scaler=steps_scaler, seed=seed, num_threads=num_threads, background=bg,
                          **extra)
        job = train_from_images(cams, images, cfg, init="sfm", sfm_options={"seed": seed, "num_threads": num_threads})
        m, train_s = job.model, job.train_s
        t0 = time.perf_counter()
        aggregate_models([AggregationPart("profile", m, tuple(cams))],
                         AggregateConfig(epochs=epochs, background=bg, seed=seed, num_threads=num_threads))
        agg_s = time.perf_counter() - t0
        for key, v in (("k", k), ("train_s", train_s), ("init_s", job.init_s),
                       ("model_bytes", float(m.nbytes())), ("aggregate_s", agg_s)):
            out[key].append(float(v))
        if log is not None:
            log(f"k={k}: init {job.init_s:.1f} s ({job.init_method}), train {train_s:.1f} s, "
                f"{len(m)} Gaussians ({m.nbytes()} bytes), aggregate {agg_s:.1f} s")
    return out
