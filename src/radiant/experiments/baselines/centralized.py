"""Centralized 3DGS: every training image collected on one node and one model trained there from
the scene's sparse points (``--init sparse``), the standard schedule (7,000 steps at the default
scale, ``experiments.scale``), at the devices' resolution.

The collection is real: each training image crosses to the cloud through a
:class:`~radiant.runtime.transport.Transport` as a :class:`CapturedImages` message, and the
trainer trains on the decoded copies that arrived. So the method's privacy column comes from its
transport audit like every other method's (pixels crossed a tier: a violation). The transfer
times are not part of any figure: the baseline's latency is its training on one machine.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.runtime import codec
from radiant.runtime.config import short_schedule
from radiant.runtime.messages import Message
from radiant.runtime.transport import Link, Transport

#: The capture node's link to the cloud: only the audit reads what crossed it, no figure its time.
CAPTURE_LINK = Link(12.5e6)


@dataclass(frozen=True)
class CapturedImages(Message):
    """Capture -> cloud: training images with their cameras (what a centralized trainer needs)."""

    KIND: ClassVar[str] = "captured_images"
    CARRIES_PIXELS: ClassVar[bool] = True
    DEVICE_LEVEL: ClassVar[bool] = True
    device: str
    cameras: tuple[Camera, ...]
    images: tuple[np.ndarray, ...]  # each [H, W, 3] uint8

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields: dict[str, Any] = {"device": self.device,
                                  "cameras": [[c.name, int(c.width), int(c.height)] for c in self.cameras]}
        arrays: dict[str, np.ndarray] = {"K": np.stack([c.K for c in self.cameras]),
                                         "viewmat": np.stack([c.viewmat for c in self.cameras])}
        for i, im in enumerate(self.images):
            arrays[f"image.{i}"] = np.ascontiguousarray(im, dtype=np.uint8)
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        cams = tuple(Camera(str(n), np.array(p.arrays["K"][i]), np.array(p.arrays["viewmat"][i]), int(w), int(h))
                     for i, (n, w, h) in enumerate(p.fields["cameras"]))
        return cls(str(p.fields["device"]), cams, tuple(np.array(p.arrays[f"image.{i}"]) for i in range(len(cams))))


@dataclass
class CentralizedRun:
    model: GaussianModel
    info: dict
    transport: Transport


def centralized_config(steps: int, schedule: str, *, seed: int, background: tuple[float, float, float],
                       backend: str, num_threads: int | None, overrides: dict[str, Any] | None = None):
    """The trainer configuration of the centralized baseline (see ``ExperimentScale``)."""
    from radiant.train import TrainConfig

    kw: dict[str, Any] = dict(seed=seed, background=background, backend=backend, num_threads=num_threads)
    if schedule == "paper":
        kw.update(iters=20_000, steps_scaler=steps / 20_000)
    elif schedule == "short":
        kw.update(iters=steps, steps_scaler=1.0, **short_schedule(steps, 1.0))
    else:
        raise ValueError(f"unknown centralized schedule {schedule!r} (paper or short)")
    kw.update(overrides or {})
    return TrainConfig(**kw)


def train_centralized(loader: Any, names: list[str], points: np.ndarray, colors: np.ndarray, config: Any,
                      progress: Any = False) -> CentralizedRun:
    """Collect the ``names`` images of ``loader`` (a ``radiant.data.ImageLoader``) on the cloud and
    train there from ``points``/``colors``."""
    from radiant.train import train_from_images

    transport = Transport({"capture": "device", "cloud": "cloud"}, {("capture", "cloud"): CAPTURE_LINK})
    cams: list[Camera] = []
    images: list[np.ndarray] = []
    for name in names:  # one message per image: the survey's images as they are uploaded
        sent = CapturedImages("capture", (loader.camera(name),), (loader.load_uint8(name),))
        got = transport.send("capture", "cloud", sent)
        cams.extend(got.cameras)
        images.extend(got.images)
    if len(points) == 0:
        raise ValueError("centralized: the scene has no sparse points to start from (--init sparse)")
    t0, cpu0 = time.perf_counter(), time.process_time()
    job = train_from_images(cams, images, config, init="sparse", points=points, colors=colors, progress=progress)
    if job.result is None:
        raise RuntimeError(f"centralized: nothing was trained: {job.message}")
    info = {"steps": int(job.steps), "init_points": int(job.n_points), "train_s": float(job.train_s),
            "host_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0, "images": len(cams),
            "image_size": [cams[0].width, cams[0].height], "upload_bytes": transport.bytes_sent(),
            "gaussians": len(job.model)}
    return CentralizedRun(job.model, info, transport)
