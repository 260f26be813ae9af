"""A device: opens its own images, initialises (SfM on them) and trains its model."""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.runtime import store
from radiant.runtime.config import StepRule
from radiant.runtime.messages import (
    DeviceResult,
    DeviceTask,
)
from radiant.runtime.roles.common import (
    CpuClock,
    Initializer,
    RoleFailure,
    compute_threads,
    fault_hook,
    warm_up_role,
)
from radiant.sfm.resolution import DEFAULT_MAX_IMAGE_SIZE, sfm_downscale


def prepare_device_process(asked_threads: int | None) -> None:
    """What a device's process does before its first task (:meth:`Device.prepare`): load SfM
    (pycolmap) and run the trainer once on synthetic views on the device's threads. A calibration's
    worker processes start the same way, so that they time a task as a device's actor times it."""
    import radiant.sfm  # noqa: F401  (pycolmap)

    warm_up_role(asked_threads)


@dataclass(frozen=True)
class DeviceConfig:
    """Everything a device is built with: where its images are, how it trains."""

    name: str
    edge: str
    image_root: Path
    """The device's own image folder (on its own node)."""
    train: Any  # radiant.train.TrainConfig (kept untyped here so this module imports without torch)
    downscale: float = 1.0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sfm: Mapping[str, Any] = field(default_factory=dict)
    workdir: Path | None = None
    """RUNDIR/devices/NAME: finished result, initial points, checkpoints (None: nothing kept)."""
    checkpoint_every: int = 0
    """Training checkpoint interval in steps (0: no checkpoints)."""
    identity: Mapping[str, Any] = field(default_factory=dict)
    """What else a saved result must match to be reused (e.g. the scene's path)."""
    fault_step: int | None = None
    """Kill the device's process once at this training step (fault injection)."""
    step_rule: StepRule | None = None
    """The step count for the task's image count (None: ``train`` as given)."""

    def train_for(self, k: int) -> Any:
        """The TrainConfig of a task of ``k`` images."""
        if self.step_rule is None:
            return self.train
        return replace(self.train, **self.step_rule.schedule_fields(k, self.train.steps_scaler))


class Device:
    """A device: opens its own images, initialises (SfM on them) and trains its model."""

    def __init__(self, config: DeviceConfig, *, initializer: Initializer | None = None) -> None:
        self.config = config
        self.name = config.name
        self._initializer = initializer
        self.node_id = "local"
        self.log: list[str] = []

    def prepare(self) -> None:
        """Load the device's software before a task arrives (torch, SfM, the trainer, the native
        kernel) and run it once on synthetic views (``radiant.train.warmup``), as a real device
        has it loaded and warm: a task's time is then its work, not the start-up of a fresh
        process."""
        prepare_device_process(self.config.train.num_threads)

    def _key(self, task: DeviceTask) -> str:
        cfg = self.config
        from radiant.train.config import RUNTIME_ONLY_FIELDS

        train = {k: v for k, v in cfg.train_for(len(task.cameras)).to_dict().items() if k not in RUNTIME_ONLY_FIELDS}
        sfm = {k: v for k, v in cfg.sfm.items() if k != "num_threads"}
        cams = [[c.name, c.width, c.height, c.K.tolist(), c.viewmat.tolist()] for c in task.cameras]
        return store.fingerprint({"cameras": cams, "downscale": cfg.downscale, "train": train, "sfm": sfm,
                                  "background": list(cfg.background), **dict(cfg.identity)})

    def _images(self, task: DeviceTask, downscale: float, *, uint8: bool = False
                ) -> tuple[list[Camera], list[np.ndarray]]:
        """The task's cameras at 1/``downscale`` size and this device's own images for them
        (float32 in [0, 1], or uint8: a quarter of the memory, for SfM at full size)."""
        from radiant.data.images import ImageLoader
        from radiant.data.scene import Scene

        root = Path(self.config.image_root)
        missing = [c.name for c in task.cameras if not (root / c.name).is_file()]
        if missing:
            raise RoleFailure(f"device {self.name} (node {self.node_id}): {len(missing)} of its images are missing "
                              f"under {root}: {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}")
        scene = Scene(root=root, cameras=list(task.cameras), image_dir=root, background=self.config.background)
        loader = ImageLoader(scene, downscale, memory_cache_bytes=0)
        names = [c.name for c in task.cameras]
        load = loader.load_uint8 if uint8 else loader.load
        return [loader.camera(n) for n in names], [load(n) for n in names]

    def run(self, task: DeviceTask) -> DeviceResult:
        """Train on the task's cameras; reuse a finished result, or resume from a checkpoint."""
        cfg = self.config
        if task.device != self.name or task.edge != cfg.edge:
            raise RoleFailure(f"device {self.name}: got the task of device {task.device} of edge {task.edge}")
        key = self._key(task)
        wd = Path(cfg.workdir) if cfg.workdir is not None else None
        if wd is not None:
            saved = store.load_message(wd / "result.rdnt", DeviceResult, key)
            if saved is not None:
                self.log.append(f"device {self.name}: reused its finished result ({len(saved.model)} Gaussians)")
                return replace(saved, reused=True, node_id=self.node_id)
        if not task.cameras:
            return DeviceResult(self.name, cfg.edge, GaussianModel.empty(), (), 0.0, 0.0, node_id=self.node_id,
                                message=f"device {self.name}: empty model: no cameras assigned")
        result = self._train(task, key, wd)
        if wd is not None:
            store.save_message(wd / "result.rdnt", result, key)
            # the result is what a rerun reuses: the checkpoints it was trained through are not read again
            shutil.rmtree(wd / "checkpoint", ignore_errors=True)
        return result

    def _train(self, task: DeviceTask, key: str, wd: Path | None) -> DeviceResult:
        from radiant.runtime.progress import should_write, write_device_progress
        from radiant.train import train_from_images
        from radiant.train.checkpoint import FILENAME as CKPT

        cfg = self.config
        cameras, images = self._images(task, cfg.downscale)
        # the clock starts after the images are read, as the calibration's does (cost_measurement):
        # the emulated init and train are these CPU seconds over their wall times, which read none
        cpu = CpuClock()
        train_cfg = cfg.train_for(len(task.cameras))
        resume = None
        if wd is not None and cfg.checkpoint_every > 0:
            ckpt_dir = wd / "checkpoint" / key
            train_cfg = replace(train_cfg, checkpoint_every=cfg.checkpoint_every, checkpoint_dir=str(ckpt_dir))
            if (ckpt_dir / CKPT).is_file():
                resume = ckpt_dir / CKPT
        resumed_step, cpu_before = 0, 0.0
        if resume is not None:
            from radiant.train.checkpoint import load_checkpoint

            ckpt = load_checkpoint(resume)
            # the training CPU time up to the checkpoint: this attempt's clock starts after it, and the
            # latency must count the work once, as an uninterrupted run would (work after the last
            # checkpoint is redone and counted in this attempt)
            resumed_step, cpu_before = int(ckpt["step"]), float(ckpt.get("cpu_seconds", 0.0))
            del ckpt
        init_path = wd / f"init-{key}.npz" if wd is not None else None
        # an earlier attempt's SfM, kept: this one reads it back (cached_initializer) and reports it as
        # it was, whether or not that attempt reached a checkpoint (one killed in its first tenth had not)
        kept = store.kept_init(init_path) if init_path is not None else None
        initializer = store.cached_initializer(init_path, self._initializer) if init_path is not None \
            else self._initializer
        fault = fault_hook("device", self.name, wd, cfg.fault_step)
        if wd is not None:  # the device's own record of every training attempt (what was redone)
            wd.mkdir(parents=True, exist_ok=True)
            with open(wd / "attempts.log", "a") as fh:
                fh.write(f"train from step {resumed_step} on node {self.node_id} (pid {os.getpid()})\n")
            # training (again): said at once, so that an earlier run's result.rdnt, older than this, no
            # longer reads as finished to the driver's progress (it stopped reporting, the whole run)
            write_device_progress(wd, resumed_step, train_cfg.schedule().total, 0)

        def progress(rec: dict) -> None:
            step = int(rec["step"]) + 1
            if wd is not None and should_write(step, int(rec["total"])):  # read by the run's driver
                write_device_progress(wd, step, int(rec["total"]), int(rec["n_gaussians"]))
            if fault is not None:
                fault(int(rec["step"]))

        # SfM sees the device's images at the size SfM needs, not at the training downscale
        sfm_cameras: list[Camera] | None = None
        sfm_images: list[np.ndarray] | None = None
        sfm_ds = sfm_downscale(task.cameras, int(cfg.sfm.get("max_image_size", DEFAULT_MAX_IMAGE_SIZE)))
        if resume is None and kept is None and abs(sfm_ds - cfg.downscale) > 1e-9:
            sfm_cameras, sfm_images = self._images(task, sfm_ds, uint8=True)
        job = train_from_images(cameras, images, train_cfg, init="sfm", sfm_options=dict(cfg.sfm),
                                initializer=initializer, init_cameras=sfm_cameras, init_images=sfm_images,
                                progress=progress, resume=resume)
        del sfm_images
        init_s, init_method, n_points = job.init_s, job.init_method, job.n_points
        ir = job.init_result
        pairs = None if ir is None else int(ir.n_verified_pairs)
        sfm_long_side = 0 if ir is None else max(max(c.width, c.height) for c in (sfm_cameras or cameras))
        if kept is not None:  # the initial points were made before the crash: report them as they were
            init_s, init_method, n_points = kept.seconds, kept.method, kept.points
            # (reported as "-" before session 25: the SfM facts came from this attempt's init, which it skipped)
            pairs, sfm_long_side = kept.verified_pairs, kept.long_side
            # (an initialisation kept before its CPU time was recorded: its wall time stands in)
            cpu_before += kept.seconds if kept.cpu_seconds is None else kept.cpu_seconds
            if resume is None:
                self.log.append(f"device {self.name}: reused its kept initialisation ({kept.method}, "
                                f"{kept.points} points) and trained from step 0")
        if resume is not None:
            self.log.append(f"device {self.name}: resumed from its checkpoint at step {resumed_step}")
        threads = compute_threads(train_cfg.num_threads)
        msg = job.message
        return DeviceResult(self.name, cfg.edge, job.model, tuple(cameras), float(init_s), float(job.train_s),
                            cpu_s=cpu.seconds() + cpu_before, threads=threads, steps=int(job.steps),
                            init_method=str(init_method), n_points=int(n_points), n_verified_pairs=pairs,
                            sfm_long_side=sfm_long_side,
                            message=msg and f"device {self.name}: {msg}", node_id=self.node_id,
                            resumed_from_step=int(resumed_step))
