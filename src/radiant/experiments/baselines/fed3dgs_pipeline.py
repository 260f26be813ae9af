"""The Fed3DGS-style cloud–device pipeline: no edges; every device uploads its model (with its
cameras, which the server renders at) straight to the cloud, and the cloud folds the models into
the global model one after another on its single machine (``baselines.fed3dgs``).

The devices are those of the system and their images are split as the even baseline splits them
(Fed3DGS plans nothing: each client trains on what it captured); the device models are the even
run's own (same tasks, same training), so only the upload and the fusion differ. The upload goes
through a :class:`~radiant.runtime.transport.Transport` over a device -> cloud link whose bandwidth
is the lower of the device's uplink and its edge's uplink to the cloud (the path's bottleneck;
the system file models no other route). The transport's privacy audit records that the cloud
received device-level camera assignments (each device's model arrives with its cameras).

Latency, on the same figures as ``runtime.clock`` (host, emulated, predicted): a device's arrival
is its init + train (emulated as in the hierarchy run) + its upload; the cloud processes arrivals
in order, each update starting when both the model has arrived and the previous update is done.
The emulated time of an update is its CPU time per thread (capped at its host time) on the
cloud at speed 1 (docs/decisions.md, "emulated edges and cloud"); its prediction is the cloud's
fitted aggregation cost F(views) at the update's number of target views.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from radiant.aggregate.retrain import AggregationPart
from radiant.experiments.baselines.fed3dgs import Fed3DGSConfig, SequentialFusion
from radiant.gaussians import GaussianModel
from radiant.runtime.messages import DeviceResult
from radiant.runtime.pipeline import Pipeline
from radiant.runtime.transport import Link, Transport


@dataclass
class Fed3DGSOutcome:
    model: GaussianModel
    transport: Transport
    latency: dict
    """The latency document: devices, the cloud's updates in order, end to end, privacy."""


def direct_links(ex: Pipeline) -> dict[tuple[str, str], Link]:
    """Device -> cloud links: the slower of the device's and its edge's uplink."""
    return {(d.name, "cloud"): Link(min(d.uplink, e.uplink)) for e in ex.system.edges for d in e.devices}


def _schedule(arrivals: list[float | None], updates: list[float | None]) -> list[tuple[float, float]] | None:
    """(start, end) of each update in order: it starts once its model is in and the last one is done."""
    out: list[tuple[float, float]] = []
    t = 0.0
    for a, u in zip(arrivals, updates, strict=True):
        if a is None or u is None:
            return None
        start = max(t, a)
        t = start + u
        out.append((start, t))
    return out


def run_fed3dgs(ex: Pipeline, device_latency: dict[str, dict], config: Fed3DGSConfig) -> Fed3DGSOutcome:
    """Upload the trained devices' models of ``ex`` (an even run, devices trained) to the cloud and
    fuse them there in order of arrival. ``device_latency``: the even run's latency.json devices."""
    nodes = {"cloud": "cloud", **{d: "device" for d in ex.device_specs}}
    links = direct_links(ex)
    transport = Transport(nodes, links)
    received: dict[str, DeviceResult] = {}
    for name, handle in ex.device_handles.items():
        result = ex.runner.get(handle)
        received[name] = transport.send(name, "cloud", result)
    threads = config.num_threads or int(torch.get_num_threads())
    devices: dict[str, dict[str, Any]] = {}
    for name, r in received.items():
        stages = device_latency[name]["stages"]
        msg = transport.messages("device_result", sender=name)[-1]
        task = ex.tasks[name]
        spec = ex.device_specs[name][1]
        link = links[(name, "cloud")]
        upload_pred = spec.cls.model_bytes.at(len(task.cameras)) / link.bandwidth + link.latency
        figures = {}
        for fig in ("host_s", "emulated_s"):
            compute = sum(stages[s][fig] for s in ("init", "train"))
            figures[fig] = compute + (msg.host_s if fig == "host_s" else msg.transfer_s)
        pred = [task.predicted.get("init"), task.predicted.get("train")]
        figures["predicted_s"] = None if any(p is None for p in pred) else sum(pred) + upload_pred  # type: ignore[arg-type]
        devices[name] = {"cameras": len(r.cameras), "gaussians": len(r.model), "upload_bytes": msg.nbytes,
                         "upload_emulated_s": msg.transfer_s, "upload_predicted_s": upload_pred,
                         "init_emulated_s": stages["init"]["emulated_s"],
                         "train_emulated_s": stages["train"]["emulated_s"], **figures}
    order = sorted(received, key=lambda n: (devices[n]["emulated_s"], n))
    fusion = SequentialFusion(config)
    updates: list[dict[str, Any]] = []
    cloud_agg = ex.system.cloud.aggregate_s
    for name in order:
        r = received[name]
        rec = fusion.add(AggregationPart(name, r.model, tuple(r.cameras)))
        views = rec.local_views + rec.global_views
        is_update = rec.global_views > 0 or rec.visible > 0
        updates.append({**rec.as_dict(), "host_s": rec.host_s,
                        "emulated_s": min(rec.cpu_s / threads, rec.host_s) if rec.cpu_s > 0 else rec.host_s,
                        "predicted_s": cloud_agg.at(views) if is_update else 0.0, "views": views})
    if fusion.model is None:
        raise RuntimeError("fed3dgs: no device produced a model")
    e2e: dict[str, Any] = {}
    for fig in ("host_s", "emulated_s", "predicted_s"):
        sched = _schedule([devices[n][fig] for n in order], [u[fig] for u in updates])
        e2e[fig] = None if sched is None else sched[-1][1]
        if sched is not None:
            for u, (start, end) in zip(updates, sched, strict=True):
                u[f"start_{fig}"], u[f"end_{fig}"] = start, end
    audit = transport.audit()
    latency = {
        "figures": {"host_s": "measured on this host", "emulated_s": "modelled hardware (as latency.json)",
                    "predicted_s": "cost model: the plan's device times, H(k) / bandwidth, the cloud's F(views)"},
        "devices": devices, "order": order, "updates": updates, "end_to_end": e2e,
        "cloud_threads": threads, "privacy": audit.as_dict(),
        "transport": {"messages": len(transport.log),
                      "bytes": {"device_to_cloud": sum(m.nbytes for m in transport.messages("device_result"))}},
    }
    return Fed3DGSOutcome(fusion.model, transport, latency)
