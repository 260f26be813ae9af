"""Every message that crosses a tier, with explicit pickle-free encode/decode (``runtime.codec``).

| message            | from -> to      | carries                                               | pixels | device-level |
|--------------------|-----------------|-------------------------------------------------------|--------|--------------|
| PlanQuery          | cloud -> edge   | a camera count                                        | no     | no           |
| PlanAnswer         | edge -> cloud   | one number (seconds, or a camera capacity)            | no     | no           |
| RegionAssignment   | cloud -> edge   | the region polygon, its cameras (poses, intrinsics)   | no     | no           |
| DeviceTask         | edge -> device  | the device's cameras and the plan's predicted times   | no     | yes          |
| DeviceResult       | device -> edge  | the device model, its cameras, timings                | no     | yes          |
| EdgeResult         | edge -> cloud   | the edge model, all its cameras (no device labels)    | no     | no           |
| CloudResult        | cloud -> caller | the global model, timings                             | no     | no           |
| EdgeSplit          | edge -> caller  | the edge's device tasks and its plan (operator record)| no     | yes          |

The two declared properties (``CARRIES_PIXELS``, ``DEVICE_LEVEL``) are what the privacy audit
checks, beside an inspection of the decoded payload (``runtime.transport``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.plan.costs import DeviceTimes, EdgeTimes
from radiant.plan.edge import DevicePlan, EdgePlan
from radiant.runtime import codec

MESSAGE_TYPES: dict[str, type[Message]] = {}


class Message:
    """Base of the message types: ``encode()`` to bytes, ``decode(bytes)`` back (same values)."""

    KIND: ClassVar[str]
    CARRIES_PIXELS: ClassVar[bool] = False
    """Declared: the payload holds image pixels (never allowed across a tier)."""
    DEVICE_LEVEL: ClassVar[bool] = False
    """Declared: the payload says which cameras a device holds (never allowed to reach the cloud)."""

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if "KIND" in cls.__dict__:
            MESSAGE_TYPES[cls.KIND] = cls

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        raise NotImplementedError(f"{type(self).__name__}.pack")

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        raise NotImplementedError(f"{cls.__name__}.unpack")

    def encode(self) -> bytes:
        fields, arrays = self.pack()
        return codec.encode(self.KIND, fields, arrays)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> Self:
        return cls.unpack(codec.decode(data, cls.KIND))


def decode_message(data: bytes | bytearray | memoryview) -> Message:
    """Any message, by the kind its header names (only the registered types)."""
    p = codec.decode(data)
    cls = MESSAGE_TYPES.get(p.kind)
    if cls is None:
        raise codec.CodecError(f"unknown message kind {p.kind!r}")
    return cls.unpack(p)


# ---------------------------------------------------------------------------- pieces
def _pack_cameras(prefix: str, cams: Sequence[Camera], fields: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    fields[prefix] = [[c.name, int(c.width), int(c.height)] for c in cams]
    arrays[f"{prefix}.K"] = np.stack([c.K for c in cams]) if cams else np.zeros((0, 3, 3))
    arrays[f"{prefix}.viewmat"] = np.stack([c.viewmat for c in cams]) if cams else np.zeros((0, 4, 4))


def _unpack_cameras(prefix: str, p: codec.Packet) -> tuple[Camera, ...]:
    K, V = p.arrays[f"{prefix}.K"], p.arrays[f"{prefix}.viewmat"]
    return tuple(Camera(str(n), np.array(K[i]), np.array(V[i]), int(w), int(h))
                 for i, (n, w, h) in enumerate(p.fields[prefix]))


def _pack_model(prefix: str, m: GaussianModel, arrays: dict[str, np.ndarray]) -> None:
    for k, t in m.tensors().items():
        arrays[f"{prefix}.{k}"] = t.detach().cpu().numpy()


def _unpack_model(prefix: str, p: codec.Packet) -> GaussianModel:
    import torch

    names = ("means", "scales", "quats", "opacities", "sh0", "shN")
    return GaussianModel(**{k: torch.from_numpy(np.array(p.arrays[f"{prefix}.{k}"], dtype=np.float32))
                            for k in names})


def _scalars(obj: Any, skip: Sequence[str]) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.name not in skip}


class _ModelMessage(Message):
    """A message of JSON-able fields, a ``model`` and (when it has one) a ``cameras`` tuple."""

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields = _scalars(self, ("model", "cameras"))
        arrays: dict[str, np.ndarray] = {}
        if hasattr(self, "cameras"):
            _pack_cameras("cameras", self.cameras, fields, arrays)
        _pack_model("model", self.model, arrays)  # type: ignore[attr-defined]
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        f = {k: v for k, v in p.fields.items() if k != "cameras"}
        if "cameras" in p.fields:
            f["cameras"] = _unpack_cameras("cameras", p)
        return cls(model=_unpack_model("model", p), **f)  # type: ignore[call-arg]


# ---------------------------------------------------------------------------- planning
@dataclass(frozen=True)
class PlanQuery(Message):
    """Cloud -> edge while planning: "how long would ``n_cameras`` take you?" (or your capacity)."""

    KIND: ClassVar[str] = "plan_query"
    edge: str
    n_cameras: int
    question: str = "completion_time"  # or "capacity"

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return _scalars(self, ()), {}

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        return cls(str(p.fields["edge"]), int(p.fields["n_cameras"]), str(p.fields["question"]))


@dataclass(frozen=True)
class PlanAnswer(Message):
    """Edge -> cloud: the answer to a :class:`PlanQuery` (seconds, or cameras for a capacity)."""

    KIND: ClassVar[str] = "plan_answer"
    edge: str
    value: float

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"edge": self.edge, "value": float(self.value)}, {}

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        return cls(str(p.fields["edge"]), float(p.fields["value"]))


@dataclass(frozen=True)
class RegionAssignment(Message):
    """Cloud -> edge: the edge's region and its cameras (names, ground positions, poses)."""

    KIND: ClassVar[str] = "region_assignment"
    edge: str
    region: BaseGeometry
    cameras: tuple[Camera, ...]
    camera_xy: np.ndarray  # [K, 2]

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields: dict[str, Any] = {"edge": self.edge}
        arrays: dict[str, np.ndarray] = {
            "region": np.frombuffer(shapely.to_wkb(self.region), dtype=np.uint8),
            "camera_xy": np.asarray(self.camera_xy, dtype=np.float64).reshape(-1, 2)}
        _pack_cameras("cameras", self.cameras, fields, arrays)
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        region = shapely.from_wkb(p.arrays["region"].tobytes())
        return cls(str(p.fields["edge"]), region, _unpack_cameras("cameras", p), np.array(p.arrays["camera_xy"]))


# ---------------------------------------------------------------------------- devices
@dataclass(frozen=True)
class DeviceTask(Message):
    """Edge -> device: which of the device's cameras to train on, and the plan's predicted times."""

    KIND: ClassVar[str] = "device_task"
    DEVICE_LEVEL: ClassVar[bool] = True
    device: str
    edge: str
    cameras: tuple[Camera, ...]
    predicted: Mapping[str, float] = field(default_factory=dict)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields: dict[str, Any] = {"device": self.device, "edge": self.edge, "predicted": dict(self.predicted)}
        arrays: dict[str, np.ndarray] = {}
        _pack_cameras("cameras", self.cameras, fields, arrays)
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        f = p.fields
        return cls(str(f["device"]), str(f["edge"]), _unpack_cameras("cameras", p),
                   {str(k): float(v) for k, v in f["predicted"].items()})


@dataclass(frozen=True)
class DeviceResult(_ModelMessage):
    """Device -> edge: the trained model, its cameras (poses and intrinsics, no pixels), timings."""

    KIND: ClassVar[str] = "device_result"
    DEVICE_LEVEL: ClassVar[bool] = True
    device: str
    edge: str
    model: GaussianModel
    cameras: tuple[Camera, ...]
    init_s: float
    train_s: float
    cpu_s: float = 0.0
    """CPU time of init + training (all threads of the device's process)."""
    threads: int = 1
    steps: int = 0
    init_method: str = ""
    n_points: int = 0
    n_verified_pairs: int | None = None
    """Image pairs SfM verified (None: not known, e.g. a resumed run's kept points)."""
    sfm_long_side: int = 0
    """Long side, in pixels, of the images the device's SfM saw (0: no SfM ran)."""
    message: str = ""
    """Non-empty when something is worth saying (e.g. the model is empty)."""
    node_id: str = "local"
    resumed_from_step: int = 0
    """The checkpoint step training resumed from (0: trained from the start)."""
    reused: bool = False
    """True when a finished result of the same inputs was reused (nothing trained)."""


@dataclass(frozen=True)
class EdgeSplit(Message):
    """Edge -> its caller (the operator) after an assignment: the device tasks to hand out and the
    edge's plan (for plan.json). Never sent to the cloud."""

    KIND: ClassVar[str] = "edge_split"
    DEVICE_LEVEL: ClassVar[bool] = True
    edge: str
    tasks: tuple[DeviceTask, ...]
    plan: EdgePlan

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields: dict[str, Any] = {
            "edge": self.edge, "tasks": [t.encode().hex() for t in self.tasks],
            "plan": {"times": dataclasses.asdict(self.plan.times),
                     "devices": [{"device": d.device, "times": dataclasses.asdict(d.times)} for d in self.plan.devices]},
        }
        arrays = {"plan.cameras": np.asarray(self.plan.cameras, dtype=np.int64)}
        for i, d in enumerate(self.plan.devices):
            arrays[f"plan.devices.{i}"] = np.asarray(d.cameras, dtype=np.int64)
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        f = p.fields
        devices = [DevicePlan(d["device"], np.array(p.arrays[f"plan.devices.{i}"]), DeviceTimes(**d["times"]))
                   for i, d in enumerate(f["plan"]["devices"])]
        plan = EdgePlan(str(f["edge"]), np.array(p.arrays["plan.cameras"]), EdgeTimes(**f["plan"]["times"]), devices)
        return cls(str(f["edge"]), tuple(DeviceTask.decode(bytes.fromhex(t)) for t in f["tasks"]), plan)


# ---------------------------------------------------------------------------- fusion
@dataclass(frozen=True)
class EdgeResult(_ModelMessage):
    """Edge -> cloud: the edge model and all its cameras, without saying which device had which."""

    KIND: ClassVar[str] = "edge_result"
    edge: str
    model: GaussianModel
    cameras: tuple[Camera, ...]
    aggregate_s: float
    cpu_s: float = 0.0
    threads: int = 1
    render_s: float = 0.0
    retrain_s: float = 0.0
    mode: str = "aggregate"
    gaussians_in: int = 0
    pruned: int = 0
    parts: int = 0
    """How many device models were fused (a count, not which)."""
    message: str = ""
    node_id: str = "local"
    fusion: dict = field(default_factory=dict)
    """What the fusion did, in counts (``FusionOutput.details``; names no device)."""


@dataclass(frozen=True)
class CloudResult(_ModelMessage):
    """Cloud -> its caller: the global model."""

    KIND: ClassVar[str] = "cloud_result"
    model: GaussianModel
    aggregate_s: float
    mode: str
    cpu_s: float = 0.0
    threads: int = 1
    gaussians_in: int = 0
    pruned: int = 0
    parts: int = 0
    message: str = ""
    node_id: str = "local"
    fusion: dict = field(default_factory=dict)
    """What the cloud's fusion did, in counts (``FusionOutput.details``)."""


@dataclass(frozen=True)
class RegionPlan(Message):
    """What the cloud knows after planning: region geometry, camera labels, region-level times."""

    KIND: ClassVar[str] = "region_plan"
    planner: str
    edge_names: tuple[str, ...]
    edge_xy: np.ndarray  # [M, 2]
    regions: tuple[BaseGeometry, ...]
    labels: np.ndarray  # [N] region index per camera
    times: np.ndarray  # [M] predicted T^m
    imbalance: tuple[float, ...]
    bounds: tuple[float, float, float, float]
    step: float | None
    iterations: int
    converged: bool
    start_times: np.ndarray
    cloud_aggregate: float
    seconds: float

    @property
    def predicted_latency(self) -> float:
        t = np.asarray(self.times)
        return float(t.max()) + self.cloud_aggregate if np.all(np.isfinite(t)) else float("inf")

    def pack(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        fields = _scalars(self, ("edge_xy", "regions", "labels", "times", "start_times"))
        arrays = {"edge_xy": np.asarray(self.edge_xy, np.float64), "labels": np.asarray(self.labels, np.int64),
                  "times": np.asarray(self.times, np.float64), "start_times": np.asarray(self.start_times, np.float64)}
        for i, g in enumerate(self.regions):
            arrays[f"regions.{i}"] = np.frombuffer(shapely.to_wkb(g), dtype=np.uint8)
        return fields, arrays

    @classmethod
    def unpack(cls, p: codec.Packet) -> Self:
        f = dict(p.fields)
        n = len(f["edge_names"])
        regions = tuple(shapely.from_wkb(p.arrays[f"regions.{i}"].tobytes()) for i in range(n))
        return cls(f["planner"], tuple(f["edge_names"]), np.array(p.arrays["edge_xy"]), regions,
                   np.array(p.arrays["labels"]), np.array(p.arrays["times"]), tuple(f["imbalance"]),
                   tuple(f["bounds"]), f["step"], int(f["iterations"]), bool(f["converged"]),
                   np.array(p.arrays["start_times"]), float(f["cloud_aggregate"]), float(f["seconds"]))
