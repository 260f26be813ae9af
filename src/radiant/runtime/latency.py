"""latency.json: every device's, edge's and the cloud's stages (host, CPU, emulated, predicted),
the end-to-end figure, where each role ran, the privacy audit, the transport's bytes, the cost profile
the plan used and what it could not foresee."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from radiant.runtime.clock import LatencyClock

if TYPE_CHECKING:
    from radiant.plan import Plan
    from radiant.runtime.calibration import ProfileChoice
    from radiant.runtime.pipeline import FusionOutcome, Pipeline

#: A device model outside this range of the profile's Gaussians per image has grown unusually.
UNUSUAL_GROWTH = (0.5, 2.0)


def latency_document(p: Pipeline, outcome: FusionOutcome, include_planning: bool = True) -> dict:
    """latency.json for a fusion outcome: stages from the delivered results, transfers from the transport."""
    clock = LatencyClock()
    rp = p.region_plan
    pred = rp.predicted_latency
    node_of = p.runner.node_ids()
    clock.add_node("cloud", "cloud", None, 1.0, predicted_total=pred if np.isfinite(pred) else None,
                   node_id=outcome.cloud.node_id)
    ep = {e.edge: e for e in p.plan_obj.edges}
    tr = outcome.transport
    for name, task in p.tasks.items():
        edge_name, spec = p.device_specs[name]
        r = outcome.device_results.get(name)
        if r is None:
            continue
        clock.add_node(name, "device", edge_name, spec.cls.speed, predicted_total=task.predicted.get("total"),
                       device_class=spec.cls.name, cameras=len(task.cameras), gaussians=len(r.model),
                       reused=r.reused, resumed_from_step=r.resumed_from_step, node_id=r.node_id,
                       init_method=r.init_method, points=r.n_points, verified_pairs=r.n_verified_pairs,
                       sfm_long_side=r.sfm_long_side, threads=r.threads, steps=r.steps,
                       departures=device_departures(p.profile_choice, len(task.cameras), r.init_method,
                                                     len(r.model)))
        wall = r.init_s + r.train_s
        # CPU time per thread, not wall time: devices sharing this host's cores do not look slower
        cpu_share = min(1.0, r.cpu_s / max(r.threads, 1) / wall) if wall > 0 and r.cpu_s > 0 else 1.0
        clock.compute(name, "init", r.init_s, task.predicted.get("init"), cpu_s=r.init_s * cpu_share)
        clock.compute(name, "train", r.train_s, task.predicted.get("train"), cpu_s=r.train_s * cpu_share)
        msg = tr.messages("device_result", sender=name)[-1]
        clock.transfer(name, "upload", msg.host_s, msg.transfer_s, msg.nbytes, task.predicted.get("com"))
    for e in p.system.edges:
        er = outcome.edge_results.get(e.name)
        if er is None:
            continue
        clock.add_node(e.name, "edge", "cloud", 1.0, predicted_total=ep[e.name].times.total, node_id=er.node_id)
        cpu = er.cpu_s / max(er.threads, 1) if er.cpu_s > 0 else None
        clock.compute(e.name, "aggregate", er.aggregate_s, ep[e.name].times.aggregate,
                      cpu_s=None if cpu is None else min(cpu, er.aggregate_s))
        msg = tr.messages("edge_result", sender=e.name)[-1]
        clock.transfer(e.name, "upload", msg.host_s, msg.transfer_s, msg.nbytes, ep[e.name].times.com)
        clock.nodes[e.name].info.update(mode=er.mode, gaussians=len(er.model), render_s=er.render_s,
                                        retrain_s=er.retrain_s, parts=er.parts, fusion=er.fusion)
    c = outcome.cloud
    cpu = c.cpu_s / max(c.threads, 1) if c.cpu_s > 0 else None
    clock.compute("cloud", "aggregate", c.aggregate_s, rp.cloud_aggregate,
                  cpu_s=None if cpu is None else min(cpu, c.aggregate_s))
    clock.nodes["cloud"].info.update(mode=c.mode, gaussians=len(c.model), fusion=c.fusion)
    doc = clock.as_dict()
    doc["executor"] = p.cfg.executor
    doc["nodes"] = node_of
    held = p.runner.fusion_cpus()
    if held:  # edges that fused on CPUs they held, beside devices on their node
        doc["edge_fusion_cpus"] = held
    if outcome.failed:
        doc["failed"] = dict(outcome.failed)
    if include_planning:
        doc["planning"] = {"host_s": p.timings.get("plan_s"), "arp_host_s": rp.seconds,
                           "note": "planning runs before capture; not part of the end-to-end figure"}
    audit = tr.audit()
    if p.transport is not tr:
        plan_audit = p.transport.audit()
        audit.violations.extend(plan_audit.violations)
        audit.ok = audit.ok and plan_audit.ok
        audit.messages += plan_audit.messages
    doc["privacy"] = audit.as_dict()
    doc["transport"] = {"messages": len(tr.log) + (len(p.transport.log) if p.transport is not tr else 0),
                        "bytes": {"device_to_edge": sum(m.nbytes for m in tr.messages("device_result")),
                                  "edge_to_cloud": sum(m.nbytes for m in tr.messages("edge_result"))}}
    doc["host_wall_s"] = dict(p.timings)
    doc["profile"] = profile_report(p.profile_choice, p.timings.get("total_s"))
    doc["device_training"] = p.settings.device_settings()
    doc["regions"] = region_balance(doc, p.plan_obj)
    departures = {n: d["departures"] for n, d in doc["devices"].items() if d.get("departures")}
    if departures:
        doc["departures"] = departures
    return doc


def profile_report(choice: ProfileChoice, total_s: float | None) -> dict[str, Any]:
    """Which cost profile the plan used, and the share of the run (``total_s``) spent measuring it."""
    info = choice.as_dict()
    info["share_of_run"] = info["host_s"] / total_s if total_s else None
    return info


def device_departures(choice: ProfileChoice, k: int, init_method: str, gaussians: int) -> list[str]:
    """What the cost model could not foresee for a device of ``k`` images (issue 12, item 4): reported,
    not corrected. A device the plan gave no image did nothing the model priced: nothing to report."""
    if k == 0:
        return []
    out = []
    if init_method == "fallback":
        out.append("initialisation fell back to points sampled in its cameras' frusta (SfM triangulated too few)")
    elif init_method not in ("sfm", "checkpoint"):
        out.append(f"initialised from {init_method} points, not by the SfM the profile priced")
    gpi = choice.gaussians_per_image
    if gpi and k > 0:
        growth = gaussians / (gpi * k)
        if not UNUSUAL_GROWTH[0] <= growth <= UNUSUAL_GROWTH[1]:
            out.append(f"{gaussians} Gaussians, {growth:.2f}x the profile's {gpi:.0f} per image")
    return out


def region_balance(latency: dict, plan: Plan) -> dict:
    """Each region's predicted and emulated T^m and the imbalance max|T^m - mean| / mean of both,
    over the regions that were given cameras (``idle``: those the plan left without any)."""
    pred = {e.edge: float(e.times.total) for e in plan.edges}
    emul = {n: e["total"]["emulated_s"] for n, e in latency["edges"].items()}
    idle = sorted(plan.idle_edges)

    def imbalance(times: dict) -> float | None:
        vals = np.array([v for n, v in times.items() if n not in idle and v is not None and np.isfinite(v)],
                        dtype=np.float64)
        if vals.size == 0 or vals.mean() <= 0:
            return None
        return float(np.max(np.abs(vals - vals.mean())) / vals.mean())

    return {"predicted_s": pred, "emulated_s": emul, "imbalance_predicted": imbalance(pred),
            "imbalance_emulated": imbalance(emul), "idle": idle}
