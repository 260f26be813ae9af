"""The device training settings of a run, as the log, latency.json and report.md state them (issue 17:
``radiant run`` and the experiments train every device the same way and say how)."""

from __future__ import annotations

from typing import Any


def device_settings(p: Any) -> dict:
    """A pipeline's device settings: step rule and schedule (with the step counts of a mean device
    share), densification criterion and threshold, image size, overrides."""
    share = max(1, round(len(p.train_names) / max(len(p.device_specs), 1)))
    tc = p.train_config(share)
    s = tc.schedule()
    return {"step_rule": p.cfg.step_rule, "steps_per_image": p.cfg.steps_per_image, "iters": p.cfg.iters,
            "steps_scaler": p.cfg.steps_scaler, "schedule": p.cfg.schedule, "mean_share_images": share,
            "mean_share_steps": s.total, "densify_from_to_every": [s.densify_start, s.densify_stop, s.densify_every],
            "absgrad": tc.absgrad, "grow_grad2d": tc.grow_grad2d, "prune_opa": tc.prune_opa,
            "downscale": p.cfg.downscale, "overrides": dict(p.cfg.train_overrides)}


def settings_line(d: dict) -> str:
    """One log line of :func:`device_settings`."""
    start, stop, every = d["densify_from_to_every"]
    return (f"device training ({d['step_rule']} step rule): {d['mean_share_steps']} steps for a mean share of "
            f"{d['mean_share_images']} images, schedule {d['schedule']}, densify steps {start}-{stop} every {every}, "
            f"absgrad {d['absgrad']}, grow_grad2d {d['grow_grad2d']}")
