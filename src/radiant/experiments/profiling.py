"""Measured cost points for planning profiles: device init/train time and model size against the
number of images k, and the edge aggregation time for k cameras (on this host).

For each k a device-like job runs for real (``radiant.runtime.cost_measurement.measure_costs``): the
k training images of the scene nearest to a fixed spot (a compact patch, as a device's run of
cameras is) are initialised with SfM (``radiant.sfm.initialize_points``) and trained with the
real trainer; the model's bytes are its parameter bytes; then the edge aggregation of that model
over its k cameras (synthetic views + retraining for ``epochs`` epochs) is timed.
``radiant profile`` fits cost functions to these points.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

AGGREGATE_EPOCHS = 10
"""The epochs a measured aggregation retrains for (``radiant profile`` records them in the file, so
a run of other epochs is priced in proportion)."""


def measure_points(
    scene_dir: str | Path,
    counts: Sequence[int],
    steps_scaler: float,
    *,
    epochs: int = AGGREGATE_EPOCHS,
    downscale: float = 1.0,
    iters: int = 20_000,
    seed: int = 0,
    num_threads: int | None = None,
    schedule: str = "short",
    log: Callable[[str], None] | None = None,
) -> dict[str, list[float]]:
    """``schedule``: ``"short"`` (densify every 100 actual steps, as ``radiant experiment fusion``
    and ``radiant demo`` train devices; see ``radiant.runtime.config.short_schedule``) or
    ``"paper"`` (every 3DGS step count scaled by ``steps_scaler``). Every count trains ``iters``
    steps (the fixed step rule); ``radiant run`` measures its own step rule through
    :func:`radiant.runtime.cost_measurement.measure_costs`, which this calls.

    ``{"k": [...], "train_s": [...], "init_s": [...], "model_bytes": [...], "aggregate_s": [...]}``,
    one entry per count in ``counts`` (ValueError if a count exceeds the scene's training images);
    times are CPU seconds per thread, as the latency clock emulates them."""
    from radiant.aggregate.retrain import AggregateConfig
    from radiant.data import load_scene
    from radiant.data.images import ImageLoader
    from radiant.runtime.config import StepRule
    from radiant.runtime.cost_measurement import CalibrationJob, measure_costs
    from radiant.train import TrainConfig

    if schedule not in ("short", "paper"):
        raise ValueError(f"unknown training schedule {schedule!r} (short or paper)")
    scene = load_scene(scene_dir)
    loader = ImageLoader(scene, downscale)
    train = scene.train_cameras
    ks = [int(k) for k in counts]
    if not ks or min(ks) < 1:
        raise ValueError(f"{scene_dir}: profile counts must be positive integers, got {list(counts)}")
    if max(ks) > len(train):
        raise ValueError(f"{scene_dir}: a count of {max(ks)} images exceeds the scene's {len(train)} training images")
    bg = (float(scene.background[0]), float(scene.background[1]), float(scene.background[2]))
    rule = StepRule("fixed", iters, schedule=schedule)  # type: ignore[arg-type]

    def train_for(k: int) -> TrainConfig:
        return TrainConfig(steps_scaler=steps_scaler, seed=seed, num_threads=num_threads, background=bg,
                           **rule.schedule_fields(k, steps_scaler))

    job = CalibrationJob([loader.camera(c.name) for c in train], loader.load, scene.ground_xy(train), train_for,
                         {"seed": seed, "num_threads": num_threads},
                         AggregateConfig(epochs=epochs, background=bg, seed=seed, num_threads=num_threads),
                         "aggregate", "aggregate", epochs, {}, fusion_growth=False)
    pts = measure_costs(job, ks, log)
    return {key: pts[key] for key in ("k", "train_s", "init_s", "model_bytes", "aggregate_s")}
