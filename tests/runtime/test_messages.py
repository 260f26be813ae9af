"""Every message type round-trips through its pickle-free encoding; kept files refuse pickles."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import shapely
import torch

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.plan.costs import DeviceTimes, EdgeTimes
from radiant.plan.edge import DevicePlan, EdgePlan
from radiant.runtime import codec, store
from radiant.runtime.messages import (
    MESSAGE_TYPES,
    CloudResult,
    DeviceResult,
    DeviceTask,
    EdgeResult,
    EdgeSplit,
    Message,
    PlanAnswer,
    PlanQuery,
    RegionAssignment,
    RegionPlan,
    decode_message,
)


def cam(name: str, x: float = 0.0) -> Camera:
    V = np.eye(4)
    V[:3, 3] = [x, 0.5, 2.0]
    return Camera(name, np.array([[10.0, 0, 5], [0, 11.0, 4], [0, 0, 1]]), V, 10, 8)


def model(n: int) -> GaussianModel:
    g = torch.Generator().manual_seed(n)
    return GaussianModel(torch.randn(n, 3, generator=g), torch.randn(n, 3, generator=g), torch.randn(n, 4, generator=g),
                         torch.randn(n, generator=g), torch.randn(n, 1, 3, generator=g),
                         torch.randn(n, 15, 3, generator=g))


def examples():
    cams = (cam("a.png"), cam("b.png", 1.0))
    task = DeviceTask("d0", "e0", cams, {"init": 1.0, "train": 2.5, "com": 0.1, "total": 3.6})
    plan = EdgePlan("e0", np.array([0, 1], np.int64), EdgeTimes(3.0, 1.0, 0.5),
                    [DevicePlan("d0", np.array([0, 1], np.int64), DeviceTimes(1.0, 2.5, 0.1))])
    return [
        PlanQuery("e0", 12), PlanQuery("e0", 0, "capacity"), PlanAnswer("e0", float("inf")), PlanAnswer("e0", 3.25),
        RegionAssignment("e0", shapely.box(0, 0, 2, 3), cams, np.array([[0.0, 1.0], [1.0, 1.0]])),
        task,
        DeviceResult("d0", "e0", model(7), cams, 1.5, 2.5, cpu_s=3.0, threads=2, steps=30, init_method="sfm",
                     n_points=40, message="hi", node_id="n1", resumed_from_step=10, reused=False),
        DeviceResult("d1", "e0", GaussianModel.empty(3), (), 0.0, 0.0, message="empty"),
        EdgeSplit("e0", (task,), plan),
        EdgeResult("e0", model(5), cams, 4.0, cpu_s=3.0, render_s=1.0, retrain_s=3.0, gaussians_in=12, pruned=7,
                   parts=2, node_id="n2"),
        CloudResult(model(3), 2.0, "merge", gaussians_in=5, parts=2),
        RegionPlan("radiant", ("e0", "e1"), np.array([[0.0, 0], [5, 5]]), (shapely.box(0, 0, 2, 2), shapely.box(2, 0, 4, 2)),
                   np.array([0, 1, 1]), np.array([3.0, 4.0]), (0.5, 0.1), (0.0, 0.0, 4.0, 2.0), None, 3, True,
                   np.array([2.0, 5.0]), 1.5, 0.01),
    ]


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    if isinstance(a, GaussianModel):
        for k, t in a.tensors().items():
            assert torch.equal(t, b.tensors()[k]), k
    elif isinstance(a, Camera):
        assert (a.name, a.width, a.height) == (b.name, b.width, b.height)
        assert np.array_equal(a.K, b.K) and np.array_equal(a.viewmat, b.viewmat)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    elif isinstance(a, shapely.Geometry):
        assert a.equals_exact(b, 0.0)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, float) and np.isinf(a):
        assert a == b
    else:
        assert a == b, (a, b)


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_every_message_round_trips(message) -> None:
    data = message.encode()
    assert isinstance(data, bytes) and data.startswith(codec.MAGIC)
    assert_same(type(message).decode(data), message)
    assert_same(decode_message(data), message)


def hierarchy_types() -> dict[str, type[Message]]:
    """The hierarchy's own messages (others register theirs too: tests, and the centralized baseline's
    captured images, which are the one message meant to carry pixels)."""
    return {k: cls for k, cls in MESSAGE_TYPES.items() if cls.__module__ == "radiant.runtime.messages"}


def test_every_registered_type_has_an_example() -> None:
    kinds = {type(m).KIND for m in examples()}
    assert set(hierarchy_types()) <= kinds


def test_declared_privacy_properties() -> None:
    assert DeviceTask.DEVICE_LEVEL and DeviceResult.DEVICE_LEVEL and EdgeSplit.DEVICE_LEVEL
    assert not (EdgeResult.DEVICE_LEVEL or RegionAssignment.DEVICE_LEVEL or CloudResult.DEVICE_LEVEL)
    assert not any(cls.CARRIES_PIXELS for cls in hierarchy_types().values())


def test_the_order_of_imports_does_not_matter() -> None:
    import radiant.experiments.baselines.centralized  # noqa: F401  (registers the captured-images message)

    test_every_registered_type_has_an_example()
    test_declared_privacy_properties()


def test_codec_refuses_foreign_truncated_and_mistyped_bytes() -> None:
    data = PlanQuery("e0", 3).encode()
    with pytest.raises(codec.CodecError, match="magic"):
        codec.decode(pickle.dumps({"a": 1}))
    with pytest.raises(codec.CodecError, match="truncated"):
        codec.decode(DeviceResult("d0", "e0", model(4), (), 0.0, 0.0).encode()[:-10])
    with pytest.raises(codec.CodecError, match="expected"):
        PlanAnswer.decode(data)
    with pytest.raises(TypeError, match="dtype"):
        codec.encode("x", {}, {"o": np.array([object()])})


class Boom:
    def __reduce__(self):
        import os

        return (os.system, ("touch /tmp/radiant-pickle-was-executed",))


def test_a_crafted_pickle_in_a_run_folder_is_refused_not_executed(tmp_path) -> None:
    import os

    marker = "/tmp/radiant-pickle-was-executed"
    if os.path.exists(marker):
        os.unlink(marker)
    path = tmp_path / "devices" / "d0" / "result.rdnt"
    path.parent.mkdir(parents=True)
    path.write_bytes(pickle.dumps(Boom()))
    with pytest.raises(store.RunFileError, match="result.rdnt"):
        store.load_message(path, DeviceResult, "key")
    assert not os.path.exists(marker)


def test_kept_messages_are_reused_only_for_the_same_inputs(tmp_path) -> None:
    r = DeviceResult("d0", "e0", model(6), (cam("a.png"),), 1.0, 2.0)
    p = tmp_path / "r.rdnt"
    store.save_message(p, r, "key-1")
    assert_same(store.load_message(p, DeviceResult, "key-1"), r)
    assert store.load_message(p, DeviceResult, "key-2") is None
    assert store.load_message(tmp_path / "absent.rdnt", DeviceResult, "key-1") is None
    with pytest.raises(store.RunFileError):
        store.load_message(p, EdgeResult)
