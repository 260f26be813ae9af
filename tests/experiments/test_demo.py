"""`radiant demo` end to end at toy sizes: every output file, the merge-vs-aggregate comparison."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_demo_writes_report_with_comparison(tmp_path: Path) -> None:
    from radiant.cli import main

    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--cameras", "16", "--steps-per-image", "10", "--epochs", "1",
               "--downscale", "4", "--threads", "2", "--no-progress", "--executor", "local"])
    # (the Ray path of the same pipeline is tested on a multi-node cluster in tests/runtime/test_ray_run.py;
    # a Ray instance another test left running in this process would not offer System 2's resources)
    assert rc == 0
    for name in ("report.md", "metrics.json", "latency.json", "plan.json", "global.ply", "plan.png", "latency.png"):
        assert (out / name).exists(), name
    m = json.loads((out / "metrics.json").read_text())
    cmp = m["comparison"]
    assert set(cmp) >= {"merge", "aggregate"}
    assert cmp["aggregate"]["gaussians"] == m["gaussians"]
    report = (out / "report.md").read_text()
    assert "Merge against aggregate" in report and "Privacy audit" in report
