"""What a calibration measures (issue 12): the run's own device job, trained and fused on a few
image counts drawn from the scene, timed in CPU seconds per thread as the latency clock counts them.

:func:`measure_costs` gives the points that :mod:`radiant.runtime.calibration` fits into the
plan's cost profile: for each count k, the k cameras nearest the median camera (a compact patch,
as a device's run of cameras is; the patches are nested), their SfM initialisation, the training
the step rule gives k images (to its timed window, :func:`timed_steps`), the model's size, and the
edges' aggregation of that model over its cameras (:mod:`radiant.runtime.fusion_timing`).
:func:`default_counts` chooses the counts.
Measuring reads the scene's images in the experimenter's process, like ``radiant profile``;
nothing crosses a tier.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from radiant.aggregate.retrain import AggregateConfig
from radiant.aggregate.strategy import FusionMode
from radiant.data.camera import Camera
from radiant.runtime.fusion_timing import (
    aggregation_epochs,
    owned_per_view,
    step_per_unseen_gaussian,
    timed_aggregation,
)
from radiant.runtime.roles.common import compute_threads

if TYPE_CHECKING:
    from radiant.train import TrainConfig

Log = Callable[[str], None]


@dataclass(frozen=True)
class CalibrationJob:
    """What a calibration measures: the run's own device training and fusion on the scene."""

    cameras: Sequence[Camera]
    """The scene's training cameras at the training size."""
    load_image: Callable[[str], np.ndarray]
    ground_xy: npt.NDArray[np.float64]
    """(N, 2) ground positions of ``cameras``."""
    train_for: Callable[[int], Any]
    """k -> the radiant.train.TrainConfig a device of k images trains with."""
    sfm_options: Mapping[str, Any]
    aggregation: AggregateConfig
    """The edges' aggregation (its epochs are the measured ones)."""
    edge_mode: FusionMode
    cloud_mode: FusionMode
    cloud_epochs: int
    configuration: Mapping[str, Any]
    """Everything of the run the costs depend on (part of the cache key)."""
    initializer: Callable[..., Any] | None = None
    sfm_view: Callable[[Sequence[str]], tuple[list[Camera], list[np.ndarray]]] | None = None
    """names -> those cameras and uint8 images at the size a device's SfM sees them (a device runs
    SfM at up to ``max_image_size`` px, not at the training downscale); None: the training size."""
    cloud_threads: int | None = None
    """The threads the cloud fuses with where they differ from the edges' (a local Ray instance: all
    cores, where an edge computes on one beside the devices): the largest count's aggregation is
    timed on them too, and the cloud priced by the ratio (:func:`measure_count`); None: the same."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """The scene's up direction (the ground plane's normal, for :func:`owned_per_view`)."""
    fusion_growth: bool = True
    """Measure how a fusion's step grows with its model (:func:`owned_per_view`,
    :func:`step_per_unseen_gaussian`): a run's calibration prices its edges and cloud with it;
    ``radiant profile``, whose profiles keep the fits only, does not."""

    def sfm_inputs(self, cams: Sequence[Camera]) -> dict[str, Any]:
        """``init_cameras`` / ``init_images`` of :func:`radiant.train.train_from_images` for ``cams``."""
        if self.sfm_view is None:
            return {}
        init_cameras, init_images = self.sfm_view([c.name for c in cams])
        return {"init_cameras": init_cameras, "init_images": init_images}


def default_counts(n_train: int, n_devices: int, fixed_steps: bool = False) -> tuple[int, ...]:
    """1/8, 1/4, 1/2 and 3/4 times the mean device share (each at least one more than the last),
    within the scene; under a fixed step count (``fixed_steps``) 1/2 and 1 times it, from two images.

    The fits continue along their tangents past the largest count (the training flat under a
    fixed step count, :func:`apply_profile`), which is sound only where a device's Gaussians per
    image have stopped growing with its count. Under the per-image rule a larger count also trains
    more steps and so densifies more rounds: in the demo (170 steps per image, 12-image share) the
    counts 3 and 6 grew 298 and 765 Gaussians per image and its devices of 9-17 images 1,070-1,960,
    and a profile fitted up to half a share priced them at 0.39x what they took; fitted up to 3/4
    (9 images) at 0.83-1.09x, and up to a whole share at 0.86-1.26x for 1.6x the calibration time
    (31.7 s against 20.4 s: 12 % of that run). So 3/4 of a share: a short extrapolation to the
    shares the plan gives, for about 0.6 of a share's cost (the per-image cost grows about as k^1.8).
    Measured at once on the run's lanes, largest first, the smaller counts fit beside it, and each is
    trained only to its timed window (:func:`timed_steps`). One image (which SfM cannot triangulate)
    measures the floor of a device that trains from random points (:func:`_fallback_floor`).

    Under a fixed step count every count trains the whole run, whatever its images, and the
    training time hardly moves with them (the demo: 28.9 and 29.0 s at 3 and 6 images, 36.5 s at
    53): two counts, at once on two cores in one count's time, so the larger can be a whole share.
    No one-image count there: its fallback (37.8 s) set a floor above every device's time, and they
    ran at 0.73-0.80 of their predictions."""
    share = n_train / max(n_devices, 1)
    fractions = (1 / 2, 1.0) if fixed_steps else (1 / 8, 1 / 4, 1 / 2, 3 / 4)
    smallest = 2 if fixed_steps else 1
    # On a share of a few images the steps of one image push the counts past the largest fraction's;
    # they go no further than three (a quadratic's worth) there: brighton-beach-aerial's 2-image
    # share measured 1-4 images at 40 % of its run where 1-3 cost 27 %
    cap = max(3, int(round(share * fractions[-1])))
    counts: list[int] = []
    for frac in fractions:
        c = max(int(round(share * frac)), counts[-1] + 1 if counts else smallest)
        if c <= min(n_train, cap):
            counts.append(c)
    return tuple(counts) or (n_train,)


#: The timed window of a truncated calibration run (:func:`timed_steps`): this fraction of the run's
#: steps, at least WINDOW_MIN_STEPS.
WINDOW_FRACTION = 0.05
WINDOW_MIN_STEPS = 20


def timed_steps(train: TrainConfig) -> tuple[int, int] | None:
    """``(settle, until)``: a calibration trains the first ``until`` steps of ``train``'s schedule and
    continues the rest at the time per step of steps ``settle..until``; None: it trains them all.

    ``settle`` is the first step from which the model's size and a step's work stay put: after the
    last densification (no Gaussian is added or pruned after it, and neither the opacity reset nor
    the screen-space statistics run) and once the SH degree is full. A step then renders one view
    of a model of fixed size, so the time per step is stationary up to the Gaussians' slow change
    of footprint (the demo's 6-image device: 21.3, 22.8, 24.2, 23.8, 25.0 ms per step in the five
    100-step blocks after step 1,400 of 2,000, against 3.9-22.9 ms while it grew from 329 to 14,950
    Gaussians); the steps after ``settle`` are the run's costliest (47 % of that device's time for
    the last 30 % of its steps). Truncated only where it saves at least one more window."""
    s = train.schedule()
    window = max(WINDOW_MIN_STEPS, int(round(WINDOW_FRACTION * s.total)))
    settle = window  # the first steps pay one-time costs
    if train.densify:
        settle = max(settle, s.densify_stop)
    if s.sh_increase_every > 0:
        settle = max(settle, s.sh_increase_every * train.sh_degree)
    if settle + 2 * window > s.total:
        return None
    return settle, settle + window


def nested_patches(xy: npt.NDArray[np.float64], counts: Sequence[int]) -> list[npt.NDArray[np.int64]]:
    """For each count k, the k cameras nearest the median camera position (compact, nested)."""
    centre = np.median(xy, axis=0)
    order = np.argsort(np.linalg.norm(xy - centre, axis=1), kind="stable").astype(np.int64)
    return [order[:k] for k in counts]


@dataclass(frozen=True)
class CountTask:
    """One image count's measurement as plain data, so that it can run in another process."""

    k: int
    cameras: list[Camera]
    images: list[np.ndarray]
    train: TrainConfig
    """The training of a device of k images."""
    sfm_options: dict[str, Any]
    sfm_inputs: dict[str, Any]
    aggregation: AggregateConfig | None
    """The fusion to time on the trained model (its epochs set), or None."""
    initializer: Callable[..., Any] | None = None
    cloud_threads: int | None = None
    """Time the fusion on these threads too (the cloud's), or None."""
    others: tuple[Camera, ...] = ()
    """The scene's other training cameras: measure the Gaussians ownership keeps per view against
    them (:func:`owned_per_view`); empty: not measured (every count but the largest)."""
    time_unseen: bool = False
    """Time what a Gaussian no view sees costs a step (:func:`step_per_unseen_gaussian`)."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


def measure_count(task: CountTask) -> dict[str, Any]:
    """Train (and fuse) one count's device job; its costs in CPU seconds per thread of this process.

    The training runs to :func:`timed_steps`' ``until`` and is continued from there at the time per
    step of its timed window (its model has the run's final size already, so the model's bytes and
    the fusion are measured on it as they are)."""
    from radiant.aggregate.retrain import AggregationPart
    from radiant.train import train_from_images

    cut = timed_steps(task.train)
    marks: dict[int, float] = {}  # step -> wall time once that many steps are done (cut's two)

    def mark(record: Mapping[str, Any]) -> None:
        done = int(record["step"]) + 1
        if cut is not None and done in cut:
            marks[done] = time.perf_counter()

    cpu0 = time.process_time()
    res = train_from_images(task.cameras, task.images, task.train, init="sfm", sfm_options=dict(task.sfm_options),
                            initializer=task.initializer, **task.sfm_inputs,
                            until=None if cut is None else cut[1], progress=mark if cut is not None else False)
    # CPU time per thread (capped at the wall time), split over init and train as the latency clock does
    wall = res.init_s + res.train_s
    cpu = (time.process_time() - cpu0) / max(compute_threads(task.train.num_threads), 1)
    share = min(1.0, cpu / wall) if wall > 0 and cpu > 0 else 1.0
    train_wall, total = res.train_s, task.train.schedule().total
    if cut is not None and res.steps == cut[1]:  # trained to the window's end (not an empty model)
        per_step = (marks[cut[1]] - marks[cut[0]]) / (cut[1] - cut[0])
        train_wall += (total - cut[1]) * per_step
    model = res.model
    agg_s, agg_cloud_s, agg_timed = 0.0, 0.0, 0
    owned, step_per_gaussian = 0.0, 0.0
    if len(model) and task.aggregation is not None:
        epochs = task.aggregation.epochs
        agg_timed = aggregation_epochs(epochs, len(task.cameras))
        parts = [AggregationPart("calibration", model, tuple(task.cameras))]
        agg_s = timed_aggregation(parts, replace(task.aggregation, epochs=agg_timed), epochs)
        if task.others:
            owned = owned_per_view(model, task.cameras, task.others, task.up)
        if task.time_unseen:
            step_per_gaussian = step_per_unseen_gaussian(model, task.cameras, task.up,
                                                         replace(task.aggregation, epochs=agg_timed))
        if task.cloud_threads is not None:
            from radiant.train import set_threads

            agg_cloud_s = timed_aggregation(
                parts, replace(task.aggregation, epochs=agg_timed, num_threads=task.cloud_threads), epochs)
            set_threads(task.train.num_threads)  # back to the device's, for a later count in this process
    return {"k": task.k, "train_s": train_wall * share, "init_s": res.init_s * share,
            "model_bytes": float(model.nbytes()), "gaussians": float(len(model)), "aggregate_s": agg_s,
            "aggregate_cloud_s": agg_cloud_s, "owned_per_view": owned,
            "aggregate_step_per_gaussian_s": step_per_gaussian, "sfm": 1.0 if res.init_method == "sfm" else 0.0,
            "init_method": res.init_method, "steps": total if res.steps else 0, "timed_steps": res.steps,
            "aggregate_timed_epochs": agg_timed}


def warm_up(task: CountTask) -> None:
    """Not measured: the first job of a process pays one-time costs (kernel loading, allocator growth,
    SfM set-up) that would otherwise be fitted as the cost of the smallest count. (Counts measured
    in this process, one after another, as the local executor's devices run in the driver's.)"""
    from radiant.train import train_from_images

    train_from_images(task.cameras, task.images, replace(task.train, iters=10), init="sfm",
                      sfm_options=dict(task.sfm_options), initializer=task.initializer, **task.sfm_inputs)


def measure_costs(job: CalibrationJob, counts: Sequence[int], log: Log | None = None,
                  lanes: int = 1) -> dict[str, list[float]]:
    """Init, train, model bytes, Gaussians and aggregation time of a device job per image count.

    ``lanes``: how many device jobs the run itself computes at once on this host. One (the local
    executor: one device after another) measures the counts one after another here; more (a local
    Ray instance: a device per core) measures them at once, each in a worker process of its own on
    the run's threads per device, so every count is timed under the same sharing of the cores as
    the run's devices, and the calibration takes about 1/lanes of the wall time.
    """
    ks = [int(k) for k in counts]
    if not ks or min(ks) < 1:
        raise ValueError(f"calibration counts must be positive integers (got {list(counts)})")
    if max(ks) > len(job.cameras):
        raise ValueError(f"a calibration count of {max(ks)} images exceeds the scene's {len(job.cameras)} "
                         "training images")
    agg_epochs = job.aggregation.epochs if job.edge_mode == "aggregate" else job.cloud_epochs
    aggregation = replace(job.aggregation, epochs=agg_epochs) if agg_epochs > 0 else None
    patches = nested_patches(job.ground_xy, ks)
    unseen_count = sorted(set(ks))[-2] if len(set(ks)) > 1 else max(ks)

    def task(k: int, ids: npt.NDArray[np.int64]) -> CountTask:
        cams = [job.cameras[int(i)] for i in ids]
        # the cloud's threads and the owned Gaussians per view on the largest count only: its cost
        # per view is what prices the fusions past it. What an unseen Gaussian costs a step is the
        # same on any model: the second largest count times it, on the lane that would otherwise
        # wait for the largest to end
        largest = k == max(ks)
        cloud = job.cloud_threads if largest and job.cloud_mode == "aggregate" else None
        mine = {int(i) for i in ids}
        others = tuple(c for i, c in enumerate(job.cameras) if i not in mine) if largest and job.fusion_growth else ()
        return CountTask(k, cams, [job.load_image(c.name) for c in cams], job.train_for(k),
                         dict(job.sfm_options), job.sfm_inputs(cams), aggregation, job.initializer, cloud,
                         others, job.fusion_growth and k == unseen_count, job.up)

    if lanes <= 1 or len(ks) == 1:
        warm_up(task(ks[0], patches[0]))
        # one count's images at a time (at SfM size they can be large)
        results = [measure_count(task(k, ids)) for k, ids in zip(ks, patches, strict=True)]
    else:
        tasks = [task(k, ids) for k, ids in zip(ks, patches, strict=True)]
        from radiant._workers import run_in_workers
        from radiant.runtime.roles.device import prepare_device_process

        # each worker process starts as a device's actor does (its first SfM is then timed, as a
        # device's is). Its arguments are small: a spawned worker's arguments go down a pipe the
        # parent blocks on until the worker has imported, so a count's images there (the warm-up
        # on the smallest count, until session 17) started the workers one after another, 2 s apart.
        # The workers leave Ctrl-C to this process, and stop with it (radiant._workers); they exit on
        # their own once done (0.5-0.7 s of torch's teardown the run need not wait for)
        # the largest first: the smaller ones share the other lanes
        order = sorted(range(len(tasks)), key=lambda i: -tasks[i].k)
        measured = run_in_workers(measure_count, [tasks[i] for i in order], min(lanes, len(tasks)),
                                  prepare_device_process, (tasks[0].train.num_threads,))
        by_task = dict(zip(order, measured, strict=True))
        results = [by_task[i] for i in range(len(tasks))]
    out: dict[str, list[float]] = {key: [float(r[key]) for r in results]
                                   for key in ("k", "train_s", "init_s", "model_bytes", "gaussians", "aggregate_s",
                                               "aggregate_cloud_s", "owned_per_view", "aggregate_step_per_gaussian_s",
                                               "sfm")}
    for r in results:
        if log is not None:
            trained = f"{r['steps']} steps" + ("" if r["timed_steps"] == r["steps"] else
                                                 f", {r['timed_steps']} trained and the rest continued")
            log(f"calibration k={r['k']}: init {r['init_s']:.1f} s ({r['init_method']}), train "
                f"{r['train_s']:.1f} s CPU per thread ({trained}), {int(r['gaussians'])} Gaussians, "
                f"aggregate {r['aggregate_s']:.1f} s ({agg_epochs} epochs"
                + ("" if r["aggregate_timed_epochs"] in (0, agg_epochs) else
                   f", {r['aggregate_timed_epochs']} timed and the rest continued") + ")"
                + (f", {r['aggregate_cloud_s']:.1f} s on the cloud's {job.cloud_threads} threads"
                   if r["aggregate_cloud_s"] > 0 else "")
                + ("" if lanes <= 1 else f", {min(lanes, len(ks))} at once"))
    out["aggregate_epochs"] = [float(agg_epochs)] * len(ks)
    return out
