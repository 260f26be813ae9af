"""What a run calibrates (issue 12): the :class:`~radiant.runtime.cost_measurement.CalibrationJob`
of a run's configuration on its scene and system, the image counts it measures and how many at
once, and the key its profile is cached under.

Everything the costs depend on is in the key (``CalibrationJob.configuration``): the scene and its
training views, the training size and SfM's, the step rule and the trainer's settings, threads and
backend, the fusion at edges and cloud, the counts and the lanes. What does not change the work (the
seed) is left out, so runs that differ by it share a profile.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import numpy.typing as npt

from radiant.data.camera import Camera
from radiant.data.images import ImageLoader
from radiant.data.scene import Scene
from radiant.plan.system import System
from radiant.runtime.config import RunConfig
from radiant.runtime.cost_measurement import CalibrationJob, default_counts
from radiant.runtime.settings import RoleSettings, role_threads

#: Bumped when what a calibration measures changes, so that older cached profiles are not reused
#: (7: its workers start as device actors do, session 17; 8: the largest count's aggregation is
#: timed on the cloud's threads too; 9: and how a fusion's step grows with its model, session 18).
CALIBRATION_VERSION = 10


def run_calibration(cfg: RunConfig, scene: Scene, system: System, train_names: Sequence[str], loader: ImageLoader,
                    train_xy: npt.NDArray[np.float64]) -> tuple[CalibrationJob, tuple[int, ...], int]:
    """The job a run of ``cfg`` calibrates on ``scene`` and ``system`` (training views
    ``train_names``, ground positions ``train_xy``, images through ``loader``), its counts and lanes."""
    from radiant.train.config import RUNTIME_ONLY_FIELDS

    s = RoleSettings(cfg, scene, system, train_names)
    cams = [loader.camera(n) for n in train_names]
    # the seed changes which random choices are made, not what the work costs: not part of the key
    train = {k: v for k, v in s.train_config().to_dict().items() if k not in RUNTIME_ONLY_FIELDS | {"seed"}}
    lanes = calibration_lanes(cfg)
    n_devices = sum(len(e.devices) for e in system.edges)
    # the counts measured are part of the key: fits extrapolate from them, so a profile measured
    # for a smaller share (System 2's 2, 5, 10 images) must not serve a system whose devices take
    # 30 (System 1 reused it and was predicted 0.69x its emulated time)
    counts = tuple(cfg.profile_counts) or default_counts(len(cams), n_devices, cfg.step_rule == "fixed")
    cloud = calibration_cloud_threads(cfg)
    configuration = {
        "calibration": CALIBRATION_VERSION, "scene": str(Path(cfg.scene).resolve()), "train_images": len(cams),
        "image_size": [cams[0].width, cams[0].height], "downscale": cfg.downscale,
        "step_rule": asdict(cfg.step_rule_of()), "train": train, "threads": s.threads(),
        "backend": cfg.backend, "sfm": {k: v for k, v in s.sfm_options().items() if k not in ("num_threads", "seed")},
        "edge_mode": cfg.edge_mode, "edge_epochs": s.edge_epochs(), "cloud_mode": s.cloud_mode(),
        "cloud_epochs": s.cloud_epochs(), "optimise": cfg.optimise, "aggregation": cfg.aggregation,
        "fusion_adam": cfg.fusion_adam, "counts": list(counts),
        "lanes": lanes, "cloud_threads": cloud}
    job = CalibrationJob(cams, loader.load, train_xy, s.train_config, s.sfm_options(),
                         s.aggregation(s.edge_epochs()), cfg.edge_mode, s.cloud_mode(), s.cloud_epochs(),
                         configuration,  # the real SfM, not a test's initializer
                         sfm_view=sfm_view(cfg, scene, train_names), cloud_threads=cloud,
                         up=(float(scene.up[0]), float(scene.up[1]), float(scene.up[2])))
    return job, counts, lanes


def calibration_lanes(cfg: RunConfig) -> int:
    """How many device jobs run at once on this host: a local Ray instance runs a device per
    ``role_threads`` cores (so the calibration measures that many counts at once, under the same
    sharing of the cores); the local executor, and a Ray cluster whose devices are elsewhere, one."""
    if cfg.executor != "ray" or cfg.address is not None:
        return 1
    return max(1, (os.cpu_count() or 1) // max(role_threads(cfg) or 1, 1))


def calibration_cloud_threads(cfg: RunConfig) -> int | None:
    """The threads the cloud will fuse with where they differ from an edge's, else None.

    Under Ray an edge computes on one core (``role_threads``) and the cloud on all of its node's
    (``roles.cloud.cloud_threads``; this host's count stands for that node's on a cluster); the
    local executor gives every role all the cores, and ``--threads`` every role the same count."""
    from radiant.runtime.roles.cloud import cloud_threads

    edge, cloud = role_threads(cfg), cloud_threads(cfg.num_threads)
    return None if edge is None or edge == cloud else cloud


def sfm_view(cfg: RunConfig, scene: Scene, train_names: Sequence[str],
             ) -> Callable[[Sequence[str]], tuple[list[Camera], list[np.ndarray]]] | None:
    """Cameras and uint8 images at the size a device's SfM sees them, as ``Device.run`` loads
    them (None where that is the training size), so the calibration measures the same SfM."""
    from radiant.sfm.resolution import sfm_downscale

    full = [scene.camera(n) for n in train_names]
    ds = sfm_downscale(full, cfg.sfm_max_size)
    if abs(ds - cfg.downscale) <= 1e-9:
        return None
    loader = ImageLoader(scene, ds, memory_cache_bytes=0)

    def view(names: Sequence[str]) -> tuple[list[Camera], list[np.ndarray]]:
        return [loader.camera(n) for n in names], [loader.load_uint8(n) for n in names]

    return view
