"""A system file's hardware with a measured profile in place of its assumed cost functions.

The system file says *what* hardware each device is (a class with a relative ``speed``, the
base class at 1) and its memory caps; a profile says what the work *costs* on the measured host
(``radiant profile``, or the calibration of ``radiant run``). The measured host stands for the
base class, exactly as the latency emulation treats it (emulated time = host CPU time / speed),
so each device class becomes the host profile with its times divided by the class's speed,
its model bytes unchanged, and its caps kept. Edges and the cloud are emulated at speed 1: their
aggregation times become the host's measured ones.
"""

from __future__ import annotations

from dataclasses import replace

from radiant.plan.costs import DeviceClass, Polynomial
from radiant.plan.system import System


def class_on_host(host: DeviceClass, cls: DeviceClass) -> DeviceClass:
    """``cls`` (its name, speed and caps) with the host's measured costs scaled by its speed."""
    return DeviceClass(
        name=cls.name,
        train_s=host.train_s.scaled(1.0 / cls.speed),
        init_s=host.init_s.scaled(1.0 / cls.speed),
        model_bytes=host.model_bytes,
        max_images=cls.max_images,
        max_gaussians=cls.max_gaussians,
        speed=cls.speed,
        aggregate_s=None if host.aggregate_s is None else host.aggregate_s.scaled(1.0 / cls.speed),
    )


def system_with_profile(system: System, host: DeviceClass, edge_aggregate: Polynomial | None,
                        cloud_aggregate: Polynomial | None) -> System:
    """``system`` with every device class on ``host``'s measured costs; ``edge_aggregate`` /
    ``cloud_aggregate`` replace every edge's F_m and the cloud's F (None: keep the file's)."""
    classes = {name: class_on_host(host, cls) for name, cls in system.classes.items()}
    edges = tuple(
        replace(e, aggregate_s=e.aggregate_s if edge_aggregate is None else edge_aggregate,
                devices=tuple(replace(d, cls=classes[d.cls.name]) for d in e.devices))
        for e in system.edges)
    cloud = system.cloud if cloud_aggregate is None else replace(system.cloud, aggregate_s=cloud_aggregate)
    return replace(system, classes=classes, edges=edges, cloud=cloud)
