"""Transport byte accounting, emulated transfer times, privacy audit; latency graph arithmetic."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
import torch

from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.runtime.clock import LatencyClock
from radiant.runtime.messages import DeviceResult, DeviceTask, EdgeResult, Message, PlanAnswer, PlanQuery
from radiant.runtime.transport import Link, Transport


def tiny_model(n: int) -> GaussianModel:
    return GaussianModel.from_points(np.random.default_rng(0).normal(size=(n, 3)), np.zeros((n, 3), np.uint8), 3)


def cam(name: str) -> Camera:
    return Camera(name, np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]]), np.eye(4), 10, 10)


@pytest.fixture
def transport() -> Transport:
    nodes = {"cloud": "cloud", "e0": "edge", "d0": "device"}
    links = {("d0", "e0"): Link(1000.0, 0.5), ("e0", "cloud"): Link(250.0)}
    return Transport(nodes, links)


def test_transport_counts_the_encoded_bytes_and_emulates_the_link(transport: Transport) -> None:
    m = tiny_model(10)
    res = DeviceResult("d0", "e0", m, (cam("a.png"),), 1.0, 2.0)
    got = transport.send("d0", "e0", res)
    sent = transport.log[-1]
    assert sent.kind == "device_result" and sent.nbytes == len(res.encode())
    assert sent.nbytes > m.nbytes()  # the model's tensors travel whole, plus the header
    assert sent.transfer_s == pytest.approx(sent.nbytes / 1000.0 + 0.5)
    # the receiver gets a decoded copy, never the sender's object
    assert got is not res and got.model is not res.model
    assert torch.equal(got.model.means, res.model.means) and got.cameras[0].name == "a.png"
    # the reverse direction uses the same link when no downlink is given
    task = DeviceTask("d0", "e0", (cam("a.png"),))
    transport.send("e0", "d0", task)
    assert transport.log[-1].transfer_s == pytest.approx(len(task.encode()) / 1000.0 + 0.5)
    assert transport.bytes_sent(sender="d0") == sent.nbytes


def test_unknown_link_or_node_is_refused(transport: Transport) -> None:
    q = PlanQuery("e0", 3)
    with pytest.raises(ValueError, match="no link"):
        transport.send("d0", "cloud", q)
    with pytest.raises(ValueError, match="unknown node"):
        transport.send("d9", "e0", q)


@dataclass(frozen=True)
class Telemetry(Message):
    """A message type that declares no pixels, and an innocent name."""

    KIND: ClassVar[str] = "telemetry_for_test"
    edge: str
    snapshot: np.ndarray

    def pack(self):
        return {"edge": self.edge}, {"snapshot": self.snapshot}

    @classmethod
    def unpack(cls, p):
        return cls(p.fields["edge"], np.array(p.arrays["snapshot"]))


def test_privacy_audit_reads_declared_and_inspected_properties(transport: Transport) -> None:
    er = EdgeResult("e0", tiny_model(3), (cam("a.png"),), 1.0)
    transport.send("e0", "cloud", er)
    transport.send("e0", "cloud", PlanAnswer("e0", 12.5))
    assert transport.audit().ok
    # pixels under any name are found in the decoded payload
    transport.send("d0", "e0", Telemetry("e0", np.zeros((8, 8, 3), np.uint8)))
    # a device-level message reaching the cloud (declared by its type)
    transport.links[("d0", "cloud")] = Link(1.0)
    transport.send("d0", "cloud", DeviceResult("d0", "e0", tiny_model(2), (cam("a.png"),), 0.0, 0.0))
    audit = transport.audit()
    assert not audit.ok and len(audit.violations) == 2
    assert "carries images" in audit.violations[0] and "telemetry_for_test" in audit.violations[0]
    assert "device-level" in audit.violations[1]


def test_pixel_inspection_does_not_flag_models_or_camera_arrays() -> None:
    from radiant.runtime.transport import find_pixels

    assert not find_pixels(EdgeResult("e0", tiny_model(40), (cam("a.png"),) * 20, 1.0))
    assert find_pixels({"x": torch.zeros(16, 16, 3)})
    assert find_pixels([np.zeros((32, 32), np.uint8)])
    assert not find_pixels(np.zeros((100, 2)))


def test_latency_graph_follows_the_dependency_graph() -> None:
    clock = LatencyClock()
    clock.add_node("cloud", "cloud", None)
    clock.add_node("e0", "edge", "cloud")
    clock.add_node("e1", "edge", "cloud")
    clock.add_node("d0", "device", "e0", speed=2.0)
    clock.add_node("d1", "device", "e0", speed=0.5)
    clock.add_node("d2", "device", "e1", speed=1.0)
    for d, (i, t) in {"d0": (1.0, 10.0), "d1": (1.0, 2.0), "d2": (3.0, 3.0)}.items():
        clock.compute(d, "init", i)
        clock.compute(d, "train", t)
        clock.transfer(d, "upload", 0.0, 1.0, 100)
    clock.compute("e0", "aggregate", 4.0)
    clock.transfer("e0", "upload", 0.0, 2.0, 10)
    clock.compute("e1", "aggregate", 1.0)
    clock.transfer("e1", "upload", 0.0, 0.5, 10)
    clock.compute("cloud", "aggregate", 3.0)
    # emulated: d0 = 0.5 + 5 + 1 = 6.5; d1 = 2 + 4 + 1 = 7; d2 = 3 + 3 + 1 = 7
    assert clock.total("d0", "emulated_s") == pytest.approx(6.5)
    assert clock.total("d1", "emulated_s") == pytest.approx(7.0)
    # e0 = max(6.5, 7) + 4 + 2 = 13; e1 = 7 + 1 + 0.5 = 8.5; cloud = 13 + 3 = 16
    assert clock.total("e0", "emulated_s") == pytest.approx(13.0)
    assert clock.total("cloud", "emulated_s") == pytest.approx(16.0)
    # host: d0 = 1 + 10 + 0 = 11; d1 = 3; e0 = 11 + 4 = 15; e1 = 6 + 1 = 7; cloud = 18
    assert clock.total("cloud", "host_s") == pytest.approx(18.0)
    doc = clock.as_dict()
    assert doc["end_to_end"]["emulated_s"] == pytest.approx(16.0)
    assert doc["end_to_end"]["critical_path"] == ["d1", "e0", "cloud"]
    assert doc["end_to_end"]["predicted_s"] is None  # no prediction given
    assert doc["devices"]["d0"]["stages"]["train"]["emulated_s"] == pytest.approx(5.0)


def test_predicted_totals_take_precedence() -> None:
    clock = LatencyClock()
    clock.add_node("cloud", "cloud", None, predicted_total=42.0)
    clock.compute("cloud", "aggregate", 1.0, predicted_s=2.0)
    assert clock.total("cloud", "predicted_s") == 42.0
    with pytest.raises(ValueError, match="speed"):
        clock.add_node("x", "device", "cloud", speed=0.0)


def test_emulated_compute_follows_cpu_time_when_given() -> None:
    clock = LatencyClock()
    clock.add_node("cloud", "cloud", None)
    clock.add_node("d0", "device", "cloud", speed=0.5)
    st = clock.compute("d0", "train", 10.0, cpu_s=6.0)  # shared cores: 10 s wall, 6 s of its own CPU
    assert st.emulated_s == pytest.approx(12.0) and st.as_dict()["cpu_s"] == 6.0
